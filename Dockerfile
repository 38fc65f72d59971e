# syntax=docker/dockerfile:1
# One image for every service of docker-compose.yml: the tandem package installed in a venv,
# run as a non-root user; the entry points are its console scripts
# (tandem-router, tandem-sim, tandem-fc, tandem-gcs, tandem-mavlink) and rerun (the viewer).
#   docker compose build          (or: docker build -t tandem:latest .)
#   docker build --build-arg BASE_IMAGE=localhost/debian-python:bookworm -t tandem .
# Behind a TLS-intercepting proxy, hand pip the proxy's CA bundle as the build secret pipca:
#   TANDEM_PIP_CA=/etc/ssl/certs/ca-certificates.crt docker compose build
#   docker build --secret id=pipca,src=/etc/ssl/certs/ca-certificates.crt -t tandem .
#   podman-compose --podman-build-args="--network host --secret id=pipca,src=<bundle>" build
# (an empty or absent secret: pip uses its own CA bundle).
ARG BASE_IMAGE=python:3.11-slim

# The dependency list alone, from pyproject.toml: the install layer below is keyed by this
# file's content, so an edit of pyproject.toml that leaves the dependencies (the version, tool
# settings) keeps the installed dependencies cached.
FROM ${BASE_IMAGE} AS requirements
COPY pyproject.toml /tmp/pyproject.toml
RUN python3 -c "import tomllib; t = tomllib.load(open('/tmp/pyproject.toml', 'rb')); print('\n'.join(t['build-system']['requires'] + t['project']['dependencies']))" > /tmp/requirements.txt

FROM ${BASE_IMAGE}

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VIRTUAL_ENV=/opt/tandem \
    PATH=/opt/tandem/bin:$PATH \
    TANDEM_CONFIG_DIR=/etc/tandem \
    NUMBA_CACHE_DIR=/opt/tandem/numba-cache

# uid/gid 1000: files the recorder writes into the bind-mounted ./recordings belong to the
# first user of a typical Linux host (compose can run it as another uid: TANDEM_UID/TANDEM_GID).
RUN python3 -m venv /opt/tandem \
 && groupadd --gid 1000 tandem \
 && useradd --uid 1000 --gid tandem --create-home --home-dir /home/tandem tandem \
 && install -d -o tandem -g tandem /data /data/recordings \
 && install -d -m 1777 /opt/tandem/numba-cache

# Dependency layer: built from the dependency list alone, so editing the source keeps it cached.
COPY --from=requirements /tmp/requirements.txt /tmp/tandem/requirements.txt
RUN --mount=type=secret,id=pipca \
    if [ -s /run/secrets/pipca ]; then export PIP_CERT=/run/secrets/pipca; fi \
 && pip install --quiet -r /tmp/tandem/requirements.txt

# Source layer: the package itself (no network: dependencies and build backend are in place).
COPY pyproject.toml README.md /tmp/tandem/
COPY common /tmp/tandem/common
COPY messages /tmp/tandem/messages
COPY flight /tmp/tandem/flight
COPY sim /tmp/tandem/sim
COPY ground /tmp/tandem/ground
COPY bridge /tmp/tandem/bridge
COPY recorder /tmp/tandem/recorder
RUN pip install --quiet --no-deps --no-build-isolation /tmp/tandem \
 && rm -rf /tmp/tandem

# Default config at a known path (TANDEM_CONFIG_DIR); compose mounts ./config over it.
COPY config /etc/tandem

USER tandem
WORKDIR /data
# openssl: `tandem-gcs keys create` (compose's keys service) makes the Zenoh TLS certificates.
# Compile the numba kernels into the image (NUMBA_CACHE_DIR): nodes start without a JIT stall.
RUN command -v openssl >/dev/null || { echo "no openssl in the base image (tandem-gcs keys create needs it)" >&2; exit 1; } \
 && python -c "from common.timing import load_timing; from common.vehicle import load_vehicle; from flight.linearize import discrete_model; from sim.config import load_sim_config; from sim.plant import Plant; v = load_vehicle(); dt = load_timing().control_period_s; Plant(v, load_sim_config()).advance(dt); dm = discrete_model(v, dt); from flight.model import PaperModel; PaperModel(v).simulate(dm.trim.x, dm.trim.u, dt)"
CMD ["tandem-gcs", "--help"]
