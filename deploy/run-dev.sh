#!/bin/sh
# Development server: `make run` calls this as `sh deploy/run-dev.sh build/release`.
# Creates ./var (data directory) if needed, a development token if none
# exists (kept in var/dev-token, mode 0600) with its webhook signing secret
# (var/dev-webhook-secret), prints the URL, the token and a curl
# walk-through, then runs voxtetd on 127.0.0.1:8080 in the foreground
# (Ctrl-C stops it cleanly; running jobs are resumed at the next start).
# Webhooks may go to loopback receivers here (--webhook-allow-loopback 1):
# a development server and its receiver share the machine.
set -e
B=${1:-build/release}
VAR=${VOXTET_DATA_DIR:-./var}
LISTEN=${VOXTET_LISTEN:-127.0.0.1:8080}
URL="http://$LISTEN"
if [ ! -x "$B/voxtetd" ]; then
    echo "run-dev: $B/voxtetd is not built (run: make release)" >&2
    exit 1
fi
mkdir -p "$VAR"
chmod 700 "$VAR"
# A token file without its database (var/voxtetd.db removed) is stale.
if [ ! -s "$VAR/dev-token" ] || [ ! -f "$VAR/voxtetd.db" ]; then
    old=$(umask)
    umask 077
    "$B/voxtetd" token create --name dev --data-dir "$VAR" >"$VAR/dev-token.tmp" \
        2>"$VAR/dev-token.err"
    sed -n 's/^webhook secret: //p' "$VAR/dev-token.err" >"$VAR/dev-webhook-secret"
    rm -f "$VAR/dev-token.err"
    mv "$VAR/dev-token.tmp" "$VAR/dev-token"
    umask "$old"
fi
# A token made before webhooks existed gets its signing secret now.
if [ ! -s "$VAR/dev-webhook-secret" ]; then
    old=$(umask)
    umask 077
    "$B/voxtetd" token webhook-secret dev --data-dir "$VAR" >"$VAR/dev-webhook-secret" \
        2>/dev/null || rm -f "$VAR/dev-webhook-secret"
    umask "$old"
fi
chmod 600 "$VAR/dev-token"
TOKEN=$(cat "$VAR/dev-token")
cat <<MSG

  voxtetd (development) at $URL
  token:  $TOKEN
          (saved in $VAR/dev-token; make more with: $B/voxtetd token create --name NAME)
  webhook signing secret: $VAR/dev-webhook-secret (webhooks may go to loopback here)

  Dashboard: open $URL/ in a browser and sign in with the token.

  In another terminal:

    TOKEN=\$(cat $VAR/dev-token); URL=$URL
    $B/voxtet phantom sphere -o /tmp/sphere.nii.gz --n 40
    curl -s -H "Authorization: Bearer \$TOKEN" -H 'Content-Type: application/octet-stream' \\
         --data-binary @/tmp/sphere.nii.gz \$URL/v1/volumes | tee /tmp/volume.json
    VOL=\$(sed -n 's/^  "id": "\\(.*\\)",\$/\\1/p' /tmp/volume.json)
    curl -s -H "Authorization: Bearer \$TOKEN" -H 'Content-Type: application/json' \\
         -d "{\\"volume_id\\": \\"\$VOL\\", \\"params\\": {\\"telm\\": 5}, \\"outputs\\": [\\"vtu\\", \\"msh\\"]}" \\
         \$URL/v1/jobs | tee /tmp/job.json
    JOB=\$(sed -n 's/^  "id": "\\(.*\\)",\$/\\1/p' /tmp/job.json)
    curl -s -H "Authorization: Bearer \$TOKEN" \$URL/v1/jobs/\$JOB | grep -E '^  "(status|progress)"'
    curl -s -H "Authorization: Bearer \$TOKEN" -o mesh.vtu \$URL/v1/jobs/\$JOB/outputs/mesh.vtu

  (repeat the status line until "succeeded"; open mesh.vtu in ParaView)

MSG
exec "$B/voxtetd" --listen "$LISTEN" --data-dir "$VAR" --webhook-allow-loopback 1
