#!/usr/bin/env bash
# Exit 0 when a pytest run with these arguments may select tests/test_compose_podman.py (so
# .ci/run prepares podman first), 1 when it cannot: some test path is given and none is that
# file or a directory holding it. No path at all (what CI runs, `-k ...` alone): 0.
# Run from the project root.
set -uo pipefail
compose="$(realpath tests/test_compose_podman.py)"
given=0
for arg in "$@"; do
  case "$arg" in -*) continue ;; esac
  path="${arg%%::*}"
  [ -e "$path" ] || continue # an option's value (-k EXPR, -m MARK), not a path
  given=1
  real="$(realpath "$path")"
  if [ "$real" = "$compose" ]; then exit 0; fi
  if [ -d "$real" ] && [ "${compose#"$real"/}" != "$compose" ]; then exit 0; fi
done
[ "$given" -eq 0 ]
