#!/usr/bin/env bash
# Debian's Chromium for the live viewer test (tests/test_operations.py renders `up --viewer`'s
# URL headless, driven by Playwright from the test extras); idempotent, the second run is fast.
# Exit 77: not root; exit 78: the package cannot be installed (the test then fails, saying so).
set -euo pipefail
log() { echo "browser-setup: $*" >&2; }
command -v chromium >/dev/null && exit 0
if [ "$(id -u)" -ne 0 ]; then
  log "needs root (apt-get install chromium)"
  exit 77
fi
log "installing chromium"
export DEBIAN_FRONTEND=noninteractive
apt-get update -q >&2 || exit 78
apt-get install -y -q chromium >&2 || exit 78
