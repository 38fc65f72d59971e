"""Suite-wide guard: the tests leave no files in the project tree (recordings/, or any new
untracked file git would show); a run that does fails with the files named."""

from __future__ import annotations

import subprocess
from pathlib import Path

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
