#!/usr/bin/env bash
# Exit 0 when a pytest run with these arguments may select tests/test_compose_podman.py (so
# .ci/run prepares podman first), 1 when it cannot (.ci/selects.sh). Run from the project root.
exec bash "$(dirname "$0")/selects.sh" tests/test_compose_podman.py "$@"
