#!/usr/bin/env bash
# Prepare rootful podman for the compose stack (docs/compose.md); idempotent, the second run is fast.
#   1. apt-get install podman podman-compose runc debootstrap (only what is missing)
#   2. containers.conf: runc runtime, lowered default ulimits (raising rlimits is refused here)
#   3. base image localhost/debian-python:bookworm from debootstrap (cached tarball + podman import)
# Prints CONTAINERS_CONF=<path> and BASE_IMAGE=<name> on stdout: export both before podman runs.
# Cache: $TANDEM_PODMAN_CACHE (default /var/cache/tandem-podman).
# Exit 77: not root; exit 78: the packages cannot be installed (tests skip on both).
set -euo pipefail

CACHE="${TANDEM_PODMAN_CACHE:-/var/cache/tandem-podman}"
BASE_IMAGE="localhost/debian-python:bookworm"
BASE_TAR="$CACHE/debian-python-bookworm.tar"
CONF="$CACHE/containers.conf"
log() { echo "podman-setup: $*" >&2; }

if [ "$(id -u)" -ne 0 ]; then
  log "needs root (rootful podman, apt-get, debootstrap)"
  exit 77
fi

missing=()
for tool in podman podman-compose runc debootstrap; do
  command -v "$tool" >/dev/null || missing+=("$tool")
done
if [ "${#missing[@]}" -gt 0 ]; then
  log "installing ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q >&2 || exit 78
  apt-get install -y -q podman podman-compose runc debootstrap >&2 || exit 78
fi

mkdir -p "$CACHE"
cat >"$CONF" <<'CONF'
[containers]
default_ulimits = ["nofile=1024:1024", "nproc=1024:1024"]

[engine]
runtime = "runc"
CONF
export CONTAINERS_CONF="$CONF"

if ! podman image exists "$BASE_IMAGE"; then
  if [ ! -s "$BASE_TAR" ]; then
    root="$(mktemp -d "$CACHE/rootfs.XXXXXX")"
    trap 'rm -rf "$root"' EXIT
    log "debootstrap bookworm into $root"
    debootstrap --variant=minbase --include=python3,python3-venv,python3-pip,ca-certificates \
      bookworm "$root" >&2
    rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/var/lib/apt/lists/*
    tar -C "$root" -cf "$BASE_TAR.part" .
    mv "$BASE_TAR.part" "$BASE_TAR"
  fi
  log "podman import $BASE_TAR -> $BASE_IMAGE"
  podman import --quiet "$BASE_TAR" "$BASE_IMAGE" >&2
fi

echo "CONTAINERS_CONF=$CONF"
echo "BASE_IMAGE=$BASE_IMAGE"
