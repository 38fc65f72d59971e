# Source me: the project's environment in ./.venv, created on first use (python3 -m venv, then
# pip install -e '.[test]'), re-installed when pyproject.toml changed since; activated.
# TANDEM_VENV overrides the location.
_tandem_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
_tandem_venv="${TANDEM_VENV:-$_tandem_root/.venv}"
if [ ! -x "$_tandem_venv/bin/python" ]; then
  echo "tandem: creating $_tandem_venv (first use: installs the project and its test tools)" >&2
  python3 -m venv "$_tandem_venv"
fi
. "$_tandem_venv/bin/activate"
# Bytecode is cached in the venv (outside the tree), also where the shell sets
# PYTHONDONTWRITEBYTECODE: the suite starts hundreds of Python processes, and without a cache
# each one compiles the project's modules again (the generated MAVLink dialect alone: 0.5 s).
export PYTHONPYCACHEPREFIX="$_tandem_venv/pycache"
unset PYTHONDONTWRITEBYTECODE
if [ ! -e "$_tandem_venv/.tandem-installed" ] || [ "$_tandem_root/pyproject.toml" -nt "$_tandem_venv/.tandem-installed" ]; then
  python -m pip install --quiet --upgrade pip >&2
  python -m pip install --quiet -e "$_tandem_root[test]" >&2
  touch "$_tandem_venv/.tandem-installed"
fi
unset _tandem_root _tandem_venv
