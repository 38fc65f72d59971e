# The tandem SIL stack in containers (README "Docker compose"); one image, built from ./Dockerfile.
#   docker compose build                                  # the image (TANDEM_PIP_CA=<bundle> behind a TLS proxy)
#   docker compose up -d                                  # router, sim, fc, recorder, mavlink (real time)
#   docker compose run --rm gcs tandem-gcs fly spiral     # fly, print the summary
#   docker compose down                                   # the recorder closes its file on SIGTERM
# podman-compose: the same, building with
#   podman-compose --podman-build-args="--network host --secret id=pipca,src=<bundle>" build
# Bus: every node connects to the router by service name and listens on an ephemeral port; the
# router gossips the nodes' locators so they connect to one another (config/bus.toml is the
# rest). Real time by default; TANDEM_MODE=lockstep selects lockstep.
# Recordings land in ./recordings, owned by TANDEM_UID:TANDEM_GID (default 1000:1000): the
# recorder starts as root, gives the folder to that user if the engine created it, then drops
# to that user. The live viewer (profile "viewer"): http://127.0.0.1:${TANDEM_VIEWER_PORT:-9090}.

x-image: &image
  image: ${TANDEM_IMAGE:-tandem:latest}
  build:
    context: .
    args:
      BASE_IMAGE: ${TANDEM_BASE_IMAGE:-python:3.11-slim}
    secrets:
      - pipca

x-node: &node
  <<: *image
  environment: &node-env
    TANDEM_BUS_CONNECT: tcp/router:7447
    TANDEM_BUS_LISTEN: tcp/0.0.0.0:0
    # Bus security is OFF in compose until the key ring is passed as compose secrets (issue 12,
    # not done yet): every node warns at start. Local stacks (tandem-gcs up/demo) have it on.
    TANDEM_BUS_SECURITY: "off"
  volumes:
    - ./config:/etc/tandem:ro
  depends_on:
    - router

x-health: &health
  interval: 15s
  timeout: 10s
  retries: 3
  start_period: 60s

secrets:
  pipca:  # the CA bundle pip trusts during the build (empty: pip's own)
    file: ${TANDEM_PIP_CA:-./docker/empty-ca.pem}

services:
  router:
    <<: *image
    command: ["tandem-router", "--listen", "tcp/0.0.0.0:7447"]
    environment:
      TANDEM_BUS_SECURITY: "off"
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
    user: "0:0"
    environment:
      <<: *node-env
      TANDEM_RECORDER_USER: "${TANDEM_UID:-1000}:${TANDEM_GID:-1000}"
      TANDEM_RECORDINGS_HOST_DIR: "${PWD:-.}/recordings"
    volumes:
      - ./config:/etc/tandem:ro
      - ./recordings:/data/recordings
    restart: unless-stopped
    stop_grace_period: 30s
    healthcheck:
      <<: *health
      test: ["CMD", "tandem-gcs", "ping", "--node", "recorder"]

  mavlink:
    <<: *node
    command: ["tandem-mavlink", "--bind-host", "0.0.0.0", "--gcs-remote", "", "--api-remote", ""]
    restart: unless-stopped
    ports:
      - "127.0.0.1:${TANDEM_MAVLINK_GCS_PORT:-18570}:18570/udp"
      - "127.0.0.1:${TANDEM_MAVLINK_API_PORT:-14580}:14580/udp"
    healthcheck:
      <<: *health
      test: ["CMD", "tandem-mavlink", "probe", "--port", "18570", "--timeout", "8"]

  viewer:
    <<: *image
    profiles: ["viewer"]
    command: ["rerun", "--serve-web", "--bind", "0.0.0.0", "--web-viewer-port", "9090", "--port", "9876"]
    ports:
      - "127.0.0.1:${TANDEM_VIEWER_PORT:-9090}:9090"
      - "127.0.0.1:${TANDEM_VIEWER_GRPC_PORT:-9876}:9876"

  live:
    <<: *node
    profiles: ["viewer"]
    command: ["tandem-gcs", "record", "--no-file", "--connect", "rerun+http://viewer:9876/proxy"]
    restart: unless-stopped
    depends_on:
      - router
      - viewer

  gcs:
    <<: *node
    profiles: ["tools"]
    command: ["tandem-gcs", "status"]
