# The tandem SIL stack in containers (README "Docker compose"); one image, built from ./Dockerfile.
#   docker compose build                                  # the image (TANDEM_PIP_CA=<bundle> behind a TLS proxy)
#   docker compose run --no-deps --rm keys                # the bus key ring in ./keys (once; keeps an existing one)
#   docker compose up -d                                  # router, sim, fc, recorder, mavlink (real time)
#   docker compose run --rm gcs tandem-gcs fly spiral     # fly, print the summary
#   docker compose down                                   # the recorder closes its file on SIGTERM
# podman-compose: the same, building with
#   podman-compose --podman-build-args="--network host --secret id=pipca,src=<bundle>" build
# Bus: a full mesh by service name, as the local stack has it: each node listens on a fixed port
# (sim 7471, fc 7472, recorder 7474, mavlink 7475) and connects to the others and to the router;
# one-off sessions (gcs, the live recorder) listen nowhere and connect to every node, so no link
# waits on the router's gossip (Zenoh retries a connect until the peer is up). A healthcheck ping
# connects to its own node over loopback. config/bus.toml is the rest. Real time by default;
# TANDEM_MODE=lockstep selects lockstep.
# Bus security is on, as in a local stack: every frame is signed with its sender's key and every
# Zenoh link is mutual TLS. The ring (./keys, made by the `keys` service, owned by
# TANDEM_UID:TANDEM_GID) reaches each container as compose secrets under /run/secrets/keys:
# every signing key (a receiver verifies each sender by its key) and the CA certificate, but only
# the service's own TLS certificate and key; no CA key exists (ca.pem bundles the identities' own certificates). The replay windows
# persist in ./keys/state (bind-mounted, the only part of the ring a node writes).
# Recordings land in ./recordings, owned by TANDEM_UID:TANDEM_GID (default 1000:1000): the
# recorder starts as root, gives the folder to that user if the engine created it, then drops
# to that user. The live viewer (profile "viewer"): open
# http://127.0.0.1:${TANDEM_VIEWER_PORT:-9090}/?url=rerun+http://127.0.0.1:${TANDEM_VIEWER_GRPC_PORT:-9876}/proxy
# (without ?url=... the page opens on Rerun's welcome screen, not the live stream).

x-image: &image
  image: ${TANDEM_IMAGE:-tandem:latest}
  build:
    context: .
    args:
      BASE_IMAGE: ${TANDEM_BASE_IMAGE:-python:3.11-slim}
    secrets:
      - pipca

x-ring:  # secrets of every node: the five signing keys and the CA certificate
  - &key-sim {source: key-sim, target: keys/1-25.key}
  - &key-fc {source: key-fc, target: keys/1-1.key}
  - &key-gcs {source: key-gcs, target: keys/255-190.key}
  - &key-recorder {source: key-recorder, target: keys/255-191.key}
  - &key-mavlink {source: key-mavlink, target: keys/255-240.key}
  - &ca {source: ca, target: keys/ca.pem}

x-security-env: &security-env
  TANDEM_KEYRING: /run/secrets/keys
  TANDEM_SECURITY_STATE: /var/lib/tandem/security

x-node: &node
  <<: *image
  user: "${TANDEM_UID:-1000}:${TANDEM_GID:-1000}"  # the owner of ./keys
  environment:  # one-off sessions: listen nowhere, connect to every node
    TANDEM_BUS_CONNECT: tcp/router:7447,tcp/sim:7471,tcp/fc:7472,tcp/recorder:7474,tcp/mavlink:7475
    TANDEM_BUS_LISTEN: ""
    <<: *security-env
  volumes: &node-volumes
    - ./config:/etc/tandem:ro
    - ./keys/state:/var/lib/tandem/security
  depends_on:
    - router

x-loop: &loop  # the two real-time loops (sim physics, fc control): ahead of the other containers
  cap_add: [SYS_NICE]  # nice -10 on the loop's thread (common/realtime.py; SCHED_FIFO needs an RT cgroup)
  cpu_shares: 4096     # 4x the other containers' weight when the CPU is contended

x-health: &health
  interval: 15s
  timeout: 10s
  retries: 3
  start_period: 60s

secrets:
  pipca:  # the CA bundle pip trusts during the build (empty: pip's own)
    file: ${TANDEM_PIP_CA:-./docker/empty-ca.pem}
  # the bus key ring (`docker compose run --no-deps --rm keys` makes ./keys)
  key-sim: {file: ./keys/1-25.key}
  key-fc: {file: ./keys/1-1.key}
  key-gcs: {file: ./keys/255-190.key}
  key-recorder: {file: ./keys/255-191.key}
  key-mavlink: {file: ./keys/255-240.key}
  ca: {file: ./keys/ca.pem}
  tls-router-crt: {file: ./keys/router.crt}
  tls-router-key: {file: ./keys/router.tls.key}
  tls-sim-crt: {file: ./keys/1-25.crt}
  tls-sim-key: {file: ./keys/1-25.tls.key}
  tls-fc-crt: {file: ./keys/1-1.crt}
  tls-fc-key: {file: ./keys/1-1.tls.key}
  tls-gcs-crt: {file: ./keys/255-190.crt}
  tls-gcs-key: {file: ./keys/255-190.tls.key}
  tls-recorder-crt: {file: ./keys/255-191.crt}
  tls-recorder-key: {file: ./keys/255-191.tls.key}
  tls-mavlink-crt: {file: ./keys/255-240.crt}
  tls-mavlink-key: {file: ./keys/255-240.tls.key}

services:
  keys:  # run once before `up`: creates what is missing of ./keys (keys, CA, certificates)
    <<: *image
    profiles: ["tools"]
    command: ["tandem-gcs", "keys", "create", "--owner", "${TANDEM_UID:-1000}:${TANDEM_GID:-1000}"]
    user: "0:0"  # the engine creates ./keys as root: give it to the containers' user
    environment:
      TANDEM_KEYRING: /keys
      TANDEM_SECURITY_STATE: /keys/state
    volumes:
      - ./config:/etc/tandem:ro
      - ./keys:/keys

  router:
    <<: *image
    command: ["tandem-router", "--listen", "tcp/0.0.0.0:7447"]
    user: "${TANDEM_UID:-1000}:${TANDEM_GID:-1000}"
    environment:
      <<: *security-env
    volumes:
      - ./config:/etc/tandem:ro
    secrets:
      - *ca
      - {source: tls-router-crt, target: keys/router.crt}
      - {source: tls-router-key, target: keys/router.tls.key}
    ports:
      - "127.0.0.1:${TANDEM_ROUTER_PORT:-7447}:7447"

  sim:
    <<: [*node, *loop]
    command: ["tandem-sim", "--mode", "${TANDEM_MODE:-realtime}"]
    environment:
      <<: *security-env
      TANDEM_BUS_LISTEN: tcp/0.0.0.0:7471
      TANDEM_BUS_CONNECT: tcp/router:7447,tcp/fc:7472,tcp/recorder:7474,tcp/mavlink:7475
    secrets: [*key-sim, *key-fc, *key-gcs, *key-recorder, *key-mavlink, *ca,
              {source: tls-sim-crt, target: keys/1-25.crt},
              {source: tls-sim-key, target: keys/1-25.tls.key}]
    restart: unless-stopped
    healthcheck:
      <<: *health
      test: ["CMD", "tandem-gcs", "ping", "--node", "sim", "--as", "sim", "--timeout", "8",
             "--connect", "tcp/127.0.0.1:7471"]  # its own node, as its own TLS identity

  fc:
    <<: [*node, *loop]
    command: ["tandem-fc", "run", "--mode", "${TANDEM_MODE:-realtime}"]
    environment:
      <<: *security-env
      TANDEM_BUS_LISTEN: tcp/0.0.0.0:7472
      TANDEM_BUS_CONNECT: tcp/router:7447,tcp/sim:7471,tcp/recorder:7474,tcp/mavlink:7475
    secrets: [*key-sim, *key-fc, *key-gcs, *key-recorder, *key-mavlink, *ca,
              {source: tls-fc-crt, target: keys/1-1.crt},
              {source: tls-fc-key, target: keys/1-1.tls.key}]
    restart: unless-stopped
    healthcheck:
      <<: *health
      test: ["CMD", "tandem-gcs", "ping", "--node", "fc", "--as", "fc", "--timeout", "8",
             "--connect", "tcp/127.0.0.1:7472"]  # its own node, as its own TLS identity

  recorder:
    <<: *node
    command: ["tandem-recorder", "--out", "/data/recordings"]
    user: "0:0"
    environment:
      <<: *security-env
      TANDEM_BUS_LISTEN: tcp/0.0.0.0:7474
      TANDEM_BUS_CONNECT: tcp/router:7447,tcp/sim:7471,tcp/fc:7472,tcp/mavlink:7475
      TANDEM_RECORDER_USER: "${TANDEM_UID:-1000}:${TANDEM_GID:-1000}"
      TANDEM_RECORDINGS_HOST_DIR: "${PWD:-.}/recordings"
    volumes:
      - ./config:/etc/tandem:ro
      - ./keys/state:/var/lib/tandem/security
      - ./recordings:/data/recordings
    secrets: &recorder-secrets
      [*key-sim, *key-fc, *key-gcs, *key-recorder, *key-mavlink, *ca,
       {source: tls-recorder-crt, target: keys/255-191.crt},
       {source: tls-recorder-key, target: keys/255-191.tls.key}]
    restart: unless-stopped
    stop_grace_period: 30s
    healthcheck:
      <<: *health
      test: ["CMD", "tandem-gcs", "ping", "--node", "recorder", "--as", "recorder", "--timeout", "8",
             "--connect", "tcp/127.0.0.1:7474"]  # its own node, as its own TLS identity

  mavlink:
    <<: *node
    command: ["tandem-mavlink", "--bind-host", "0.0.0.0", "--gcs-remote", "", "--api-remote", ""]
    environment:
      <<: *security-env
      TANDEM_BUS_LISTEN: tcp/0.0.0.0:7475
      TANDEM_BUS_CONNECT: tcp/router:7447,tcp/sim:7471,tcp/fc:7472,tcp/recorder:7474
    secrets: [*key-sim, *key-fc, *key-gcs, *key-recorder, *key-mavlink, *ca,
              {source: tls-mavlink-crt, target: keys/255-240.crt},
              {source: tls-mavlink-key, target: keys/255-240.tls.key}]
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
    command: ["tandem-recorder", "--no-file", "--connect", "rerun+http://viewer:9876/proxy"]
    secrets: *recorder-secrets
    restart: unless-stopped
    depends_on:
      - router
      - viewer

  gcs:
    <<: *node
    profiles: ["tools"]
    command: ["tandem-gcs", "status"]
    secrets: [*key-sim, *key-fc, *key-gcs, *key-recorder, *key-mavlink, *ca,
              {source: tls-gcs-crt, target: keys/255-190.crt},
              {source: tls-gcs-key, target: keys/255-190.tls.key}]

  # Campaigns on a Dask cluster from this image (README "Campaigns"): a scheduler, N workers
  # (each case a fresh local stack inside its worker, with its own key ring), and the client.
  dask-scheduler:
    <<: *image
    profiles: ["campaign"]
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--dashboard-address", ":8787"]
    user: "${TANDEM_UID:-1000}:${TANDEM_GID:-1000}"
    ports:
      - "127.0.0.1:${TANDEM_DASK_PORT:-8786}:8786"
      - "127.0.0.1:${TANDEM_DASK_DASHBOARD_PORT:-8787}:8787"

  dask-worker:
    <<: *image
    profiles: ["campaign"]
    command: ["dask", "worker", "tcp://dask-scheduler:8786", "--nthreads", "1", "--no-dashboard",
              "--local-directory", "/tmp/dask-worker"]
    user: "${TANDEM_UID:-1000}:${TANDEM_GID:-1000}"
    volumes:
      - ./config:/etc/tandem:ro
      - ./campaign_store:/data/store
    depends_on:
      - dask-scheduler
    deploy:
      replicas: ${TANDEM_DASK_WORKERS:-2}

  campaign:  # the client: docker compose run --rm campaign tandem-gcs campaign ...
    <<: *image
    profiles: ["campaign"]
    command: ["tandem-gcs", "campaign", "/data/campaigns/smoke.toml", "--dry-run"]
    user: "${TANDEM_UID:-1000}:${TANDEM_GID:-1000}"
    volumes:
      - ./config:/etc/tandem:ro
      - ./campaigns:/data/campaigns:ro
      - ./campaign_store:/data/store
    depends_on:
      - dask-scheduler
