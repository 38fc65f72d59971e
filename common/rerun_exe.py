"""Where the Rerun executable is (the ground's viewer, the recorder's file compaction)."""

from __future__ import annotations

import shutil
from pathlib import Path


def rerun_binary() -> str:
    """The Rerun executable shipped with rerun-sdk, else ``rerun`` on PATH. Start this, not the
    ``rerun`` console script: that is a Python wrapper running the executable as its own child,
    which a stop (or the launcher's death) of the wrapper leaves running."""
    import rerun_cli

    path = Path(rerun_cli.__file__).parent / "rerun"
    return str(path) if path.exists() else shutil.which("rerun") or "rerun"
