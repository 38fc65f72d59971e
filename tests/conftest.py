"""Suite-wide guard: the tests leave no files in the project tree (recordings/, or any new
untracked file git would show); a run that does fails with the files named. And the one
``tandem-gcs demo`` flight the tests that only read its output share (``demo_flight``)."""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import NamedTuple

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _tree_files() -> set[str]:
    rec = ROOT / "recordings"
    files = {str(p.relative_to(ROOT)) for p in rec.rglob("*")} if rec.is_dir() else set()
    try:
        out = subprocess.run(
            ["git", "ls-files", "--others", "--exclude-standard"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=30,
            check=False,
        ).stdout
        files |= set(out.split())
    except (OSError, subprocess.SubprocessError):
        pass  # no git here: recordings/ alone is checked
    return files


def pytest_sessionstart(session: pytest.Session) -> None:
    session.config._tree_before = _tree_files()


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    before = getattr(session.config, "_tree_before", None)
    if before is None or getattr(session.config, "workerinput", None) is not None:
        return
    left = sorted(_tree_files() - before)
    if left:
        print(f"\nERROR: the tests left files in the project tree: {left[:20]}")
        if session.exitstatus == 0:
            session.exitstatus = 1


class DemoFlight(NamedTuple):
    """``tandem-gcs demo --json --log-dir DIR/logs`` run once in DIR (its own config on private
    ports, its own stack, lockstep): the result, the config and DIR (the recording is under
    DIR/recordings, the nodes' logs under DIR/logs)."""

    result: subprocess.CompletedProcess
    cfg: Path
    dir: Path


@pytest.fixture(scope="session")
def demo_flight(tmp_path_factory) -> DemoFlight:
    """The demo flight, flown once for the tests that only read its summary, recording and
    logs (tests/test_sil_stack.py's demo test, tests/test_report.py): each of them starts no
    stack of its own and writes only under its own tmp_path."""
    from tests.sil import BIN, make_config_dir

    tmp = tmp_path_factory.mktemp("demo")
    cfg = make_config_dir(tmp)
    result = subprocess.run(
        [str(BIN / "tandem-gcs"), "demo", "--json", "--log-dir", str(tmp / "logs")]
        + ["--config", str(cfg)],
        cwd=tmp,
        capture_output=True,
        text=True,
        timeout=300,
        stdin=subprocess.DEVNULL,
    )
    return DemoFlight(result, cfg, tmp)
