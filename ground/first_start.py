"""Whether tandem-sim's and tandem-fc's numba kernels are compiled yet (cached on disk).

A node compiles its ``@njit(cache=True)`` kernels the first time it runs after an install or
a source change (~25 s here, sim and fc side by side on 2 cores) and loads them from numba's
cache after that (~1 s). ``up`` and ``demo`` give a first start longer to answer
(:func:`start_timeout`) and say what they wait for. The check reads file names and times
only: the ground station imports no node's code.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

NODE_PACKAGES = ("sim", "flight")  # the packages whose kernels the nodes compile
SENSOR_KERNELS = ("sim/sensors.py", "flight/ekf_kernels.py")  # compiled only when the fc flies
# on the sensors (timing.toml sensors = "simulated")
COMPILE_ALLOWANCE_S = 150.0  # s added to a first start's timeout: ~25 s here, 6x for a machine
# half as fast under load


def kernel_sources(sensors: bool = True) -> list[Path]:
    """The node packages' modules holding cached numba kernels (``sensors``: also those
    compiled only for a flight on the sensors)."""
    found = []
    for name in NODE_PACKAGES:
        spec = importlib.util.find_spec(name)  # (locates the package, imports nothing)
        for folder in (spec.submodule_search_locations or []) if spec else []:
            for p in sorted(Path(folder).glob("*.py")):
                if (sensors or f"{name}/{p.name}" not in SENSOR_KERNELS) and "cache=True" in (
                    p.read_text()
                ):
                    found.append(p)
    return found


def uncompiled(sources: list[Path] | None = None, cache_dir: str | None = None) -> list[Path]:
    """The ``sources`` (default :func:`kernel_sources`) with no numba cache index at least as
    new as the file: in its ``__pycache__`` or, with ``NUMBA_CACHE_DIR`` (``cache_dir``), under
    that folder."""
    sources = kernel_sources() if sources is None else sources
    cache_dir = os.environ.get("NUMBA_CACHE_DIR") if cache_dir is None else cache_dir
    cold = []
    for src in sources:
        pattern = f"{src.stem}.*.nbi"
        index = (
            Path(cache_dir).rglob(pattern)
            if cache_dir
            else (src.parent / "__pycache__").glob(pattern)
        )
        newest = max((p.stat().st_mtime for p in index), default=None)
        if newest is None or newest < src.stat().st_mtime:
            cold.append(src)
    return cold


def start_timeout(timeout_s: float, sensors: bool, say) -> tuple[float, bool]:
    """(timeout s, first start) for a stack's start: ``timeout_s``, plus
    :data:`COMPILE_ALLOWANCE_S` when the kernels it runs (``sensors``: the fc flies on the
    sensors) are not compiled yet, said with ``say(text)``."""
    cold = uncompiled(kernel_sources(sensors))
    if not cold:
        return timeout_s, False
    total = timeout_s + COMPILE_ALLOWANCE_S
    names = ", ".join(f"{p.parent.name}/{p.name}" for p in cold)
    say(
        f"first start: tandem-sim and tandem-fc compile their numba kernels ({names}; "
        f"cached for the next start, about 25 s on 2 cores): waiting up to {total:.0f} s"
    )
    return total, True
