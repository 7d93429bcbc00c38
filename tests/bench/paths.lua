-- wrk script of the benchmarks (tests/bench/load.sh, cluster.sh): GET the
-- paths listed one per line in the file $LOAD_PATHS, round robin, with the
-- bearer token $LOAD_TOKEN; done() prints one JSON line with the figures.
local paths = {}
for line in io.lines(os.getenv("LOAD_PATHS")) do paths[#paths + 1] = line end
local token = os.getenv("LOAD_TOKEN")
local n = 0
request = function()
    n = n + 1
    return wrk.format("GET", paths[(n % #paths) + 1], {["Authorization"] = "Bearer " .. token})
end
done = function(summary, latency, requests)
    local e = summary.errors
    io.write(string.format(
        '{"requests": %d, "seconds": %.3f, "rps": %.1f, "p50_ms": %.3f, "p90_ms": %.3f, ' ..
        '"p99_ms": %.3f, "max_ms": %.3f, "socket_errors": %d, "connect": %d, "read": %d, ' ..
        '"write": %d, "non_2xx": %d, "timeouts": %d}\n',
        summary.requests, summary.duration / 1e6, summary.requests / (summary.duration / 1e6),
        latency:percentile(50) / 1000, latency:percentile(90) / 1000,
        latency:percentile(99) / 1000, latency.max / 1000,
        e.connect + e.read + e.write, e.connect, e.read, e.write, e.status, e.timeout))
end
-- $LOAD_DELAY_MS > 0 paces each connection: it waits that long after each
-- answer before its next request (a fixed offered rate instead of a flood).
local pace = tonumber(os.getenv("LOAD_DELAY_MS") or "0")
if pace > 0 then
    delay = function() return pace end
end
