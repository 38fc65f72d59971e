#!/usr/bin/env bash
# Usage: .ci/selects.sh TEST_FILE [pytest arguments...]
# Exit 0 when a pytest run with these arguments may select TEST_FILE (so .ci/run prepares what
# it needs first: podman for tests/test_compose_podman.py, Chromium for tests/test_operations.py),
# 1 when it cannot: some test path is given and none is that file or a directory holding it.
# No path at all (what CI runs, `-k ...` alone): 0. Run from the project root.
set -uo pipefail
wanted="$(realpath "$1")"
shift
given=0
for arg in "$@"; do
  case "$arg" in -*) continue ;; esac
  path="${arg%%::*}"
  [ -e "$path" ] || continue # an option's value (-k EXPR, -m MARK), not a path
  given=1
  real="$(realpath "$path")"
  if [ "$real" = "$wanted" ]; then exit 0; fi
  if [ -d "$real" ] && [ "${wanted#"$real"/}" != "$wanted" ]; then exit 0; fi
done
[ "$given" -eq 0 ]
