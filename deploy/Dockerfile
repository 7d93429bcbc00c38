# voxtetd container image (Debian 12).
#
#   docker build -f deploy/Dockerfile -t voxtetd .
#   docker run -d --name voxtetd -p 8080:8080 -v voxtet-data:/var/lib/voxtet voxtetd
#   docker exec voxtetd voxtetd token create --name NAME    # prints a token once
#
# Two stages: the first builds the release binaries (`make release`) and
# installs them under /out (`make install`); the second holds only the
# runtime libraries, curl for the health check, and /out.  The server runs
# as the unprivileged user voxtet; its data (SQLite store, volumes,
# outputs) lives in the volume /var/lib/voxtet; with VOXTET_STORE set to a
# postgresql:// URL the jobs live in PostgreSQL and several containers share
# the volume (deploy/compose.yaml).  Configuration is by
# environment variables, one per command-line flag (deploy/voxtetd.env
# documents them all): `docker run -e VOXTET_WORKERS=4 ...`.
# deploy/docker-steps.sh runs the same steps in a plain shell, and
# tests/cli/deploy.sh runs that script, since no Docker engine is assumed.

FROM debian:12 AS build
RUN apt-get update && apt-get install -y --no-install-recommends \
        build-essential pkg-config libmicrohttpd-dev libjansson-dev libsqlite3-dev \
        uuid-dev libnifti2-dev zlib1g-dev libcairo2-dev libdcmtk-dev libarchive-dev libpq-dev \
        libcurl4-openssl-dev \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY Makefile README.md ./
COPY core core
COPY server server
COPY api api
COPY migrations migrations
COPY deploy deploy
RUN make release && make install PREFIX=/usr/local DESTDIR=/out INSTALL_MODE=release

FROM debian:12
RUN apt-get update && apt-get install -y --no-install-recommends \
        libmicrohttpd12 libjansson4 libsqlite3-0 libuuid1 libnifti2-2 libznz3 zlib1g \
        libcairo2 libdcmtk17 libarchive13 libstdc++6 libpq5 libcurl4 curl ca-certificates \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --home-dir /var/lib/voxtet --shell /usr/sbin/nologin voxtet \
    && install -d -o voxtet -g voxtet -m 0700 /var/lib/voxtet
COPY --from=build /out/ /
ENV VOXTET_LISTEN=0.0.0.0:8080
ENV VOXTET_DATA_DIR=/var/lib/voxtet
ENV VOXTET_LOG_LEVEL=info
ENV VOXTET_GRACE_SECONDS=10
VOLUME ["/var/lib/voxtet"]
EXPOSE 8080
USER voxtet
STOPSIGNAL SIGTERM
HEALTHCHECK --interval=30s --timeout=5s --start-period=10s --retries=3 \
    CMD curl -fsS -o /dev/null http://127.0.0.1:8080/healthz || exit 1
ENTRYPOINT ["/usr/local/bin/voxtetd"]
