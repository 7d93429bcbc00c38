# Two voxtetd nodes on one PostgreSQL 15 job store and one shared data
# directory (README: "Several nodes on PostgreSQL").
#
#   docker compose -f deploy/compose.yaml up -d --build
#   docker compose -f deploy/compose.yaml exec node1 \
#       voxtetd token create --name alice            # prints a token once
#   docker compose -f deploy/compose.yaml exec node1 \
#       voxtetd token create --name ops --admin      # may GET /v1/nodes
#   curl -H "Authorization: Bearer $TOKEN" http://127.0.0.1:8081/v1/nodes
#
# Any node answers any request: upload through node1 (127.0.0.1:8081), the
# job runs on whichever node claims it, progress and outputs through node2
# (127.0.0.1:8082).  More nodes: copy node2 under a new name and host port.
# The volume `voxtet-data` stands for the shared POSIX file system (NFS,
# CephFS...) that nodes on several machines would mount at the same path.
# The database password is for this compose file only; set your own.

name: voxtet

x-node: &node
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  image: voxtetd
  environment: &node-env
    VOXTET_STORE: postgresql://voxtet:voxtet@postgres:5432/voxtet
    VOXTET_DATA_DIR: /var/lib/voxtet
    VOXTET_LISTEN: 0.0.0.0:8080
    VOXTET_WORKERS: "2"
    VOXTET_LEASE_SECONDS: "30"
  volumes:
    - voxtet-data:/var/lib/voxtet
  depends_on:
    postgres:
      condition: service_healthy
  restart: unless-stopped
  stop_grace_period: 20s
  healthcheck:
    # Ready: the node reaches the database and is not draining.
    test: ["CMD", "curl", "-fsS", "-o", "/dev/null", "http://127.0.0.1:8080/readyz"]
    interval: 10s
    timeout: 5s
    start_period: 15s
    retries: 3

services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: voxtet
      POSTGRES_PASSWORD: voxtet
      POSTGRES_DB: voxtet
    volumes:
      - voxtet-pg:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U voxtet -d voxtet"]
      interval: 5s
      timeout: 5s
      retries: 10
    restart: unless-stopped

  node1:
    <<: *node
    environment:
      <<: *node-env
      VOXTET_NODE_ID: node1
    ports:
      - "127.0.0.1:8081:8080"

  node2:
    <<: *node
    environment:
      <<: *node-env
      VOXTET_NODE_ID: node2
    ports:
      - "127.0.0.1:8082:8080"

volumes:
  voxtet-data:
  voxtet-pg:
