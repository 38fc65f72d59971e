"""``.ci/run`` prepares podman (apt-get, debootstrap) only when the run may select the compose
test (issue 26): ``.ci/podman-needed.sh`` decides from pytest's arguments."""

from __future__ import annotations

import subprocess

import pytest

from tests.sil import ROOT


@pytest.mark.parametrize(
    "args, needed",
    [
        ([], True),  # what CI runs: everything
        (["-k", "demo"], True),  # no path: the whole tree is collected
        (["tests"], True),
        (["."], True),
        (["tests/test_compose_podman.py::test_compose_flight"], True),
        (["tests/test_config.py", "tests/test_compose_podman.py"], True),
        (["tests/test_config.py"], False),  # the README's subset example
        (["-q", "tests/test_lint.py", "-k", "ruff"], False),
    ],
)
def test_podman_is_prepared_only_when_the_compose_test_may_run(args, needed):
    out = subprocess.run(
        ["bash", ".ci/podman-needed.sh", *args], cwd=ROOT, capture_output=True, timeout=30
    )
    assert out.returncode == (0 if needed else 1), (args, out.stderr)
