# The tandem SIL stack in containers (README "Docker compose"); one image, built from ./Dockerfile.
#   docker compose up -d                                  # router, sim, fc, recorder (real time)
#   docker compose run --rm gcs tandem-gcs fly spiral     # fly, print the summary
#   docker compose down                                   # the recorder flushes its file on SIGTERM
# Bus: every node connects to the router by service name and listens on an ephemeral port; the
# router gossips the nodes' locators so they connect to one another (config/bus.toml is the
# rest). Real time by default; TANDEM_MODE=lockstep selects lockstep.
# Recordings land in ./recordings, written as uid:gid TANDEM_UID:TANDEM_GID (default 1000:1000).

x-image: &image
  image: ${TANDEM_IMAGE:-tandem:latest}
  build:
    context: .
    args:
      BASE_IMAGE: ${TANDEM_BASE_IMAGE:-python:3.11-slim}

x-node: &node
  <<: *image
  environment:
    TANDEM_BUS_CONNECT: tcp/router:7447
    TANDEM_BUS_LISTEN: tcp/0.0.0.0:0
  volumes:
    - ./config:/etc/tandem:ro
  depends_on:
    - router

x-health: &health
  interval: 15s
  timeout: 10s
  retries: 3
  start_period: 60s

services:
  router:
    <<: *image
    command: ["tandem-router", "--listen", "tcp/0.0.0.0:7447"]
    volumes:
      - ./config:/etc/tandem:ro
    ports:
      - "127.0.0.1:${TANDEM_ROUTER_PORT:-7447}:7447"

  sim:
    <<: *node
    command: ["tandem-sim", "--mode", "${TANDEM_MODE:-realtime}"]
    restart: unless-stopped
    healthcheck:
      <<: *health
      test: ["CMD", "tandem-gcs", "ping", "--node", "sim"]

  fc:
    <<: *node
    command: ["tandem-fc", "run", "--mode", "${TANDEM_MODE:-realtime}"]
    restart: unless-stopped
    healthcheck:
      <<: *health
      test: ["CMD", "tandem-gcs", "ping", "--node", "fc"]

  recorder:
    <<: *node
    command: ["tandem-gcs", "record", "--out", "/data/recordings"]
    user: "${TANDEM_UID:-1000}:${TANDEM_GID:-1000}"
    volumes:
      - ./config:/etc/tandem:ro
      - ./recordings:/data/recordings
    stop_grace_period: 30s
    healthcheck:
      <<: *health
      test: ["CMD", "tandem-gcs", "ping", "--node", "recorder"]

  gcs:
    <<: *node
    profiles: ["tools"]
    command: ["tandem-gcs", "status"]
