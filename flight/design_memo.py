"""Memoized design solves for tandem-fc: scipy's matrix exponential and discrete Riccati
solution, the trim (:mod:`flight.trim`), keyed by the exact bytes of their inputs (and, on disk, what else changes the last
bits: the numpy and scipy versions, the machine and the BLAS thread count). Kept in
the process (a warm campaign stack builds its node again for each case: LOAD_CASE) and on disk
beside numba's kernel cache (``$NUMBA_CACHE_DIR`` or ``flight/__pycache__``, in
``tandem-design/``, at most :data:`MAX_DISK_ENTRIES` files: a fresh tandem-fc, ``up``,
``demo``). The same model, rates and weights get the arrays the solve gives, bit for bit (a
copy in the same memory layout), without the solve; any other input is solved as before. A
cache that cannot be read or written is skipped. Everything with state (warm starts,
observers, solvers, integrators) is still built new: only pure results are kept."""

from __future__ import annotations

import hashlib
import os
import platform
import tempfile
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

import numpy as np
import scipy

MAX_ENTRIES = 128  # results kept in the process (LRU): a design has a few dozen
MAX_DISK_ENTRIES = 1024  # files kept on disk (the oldest removed): a weight sweep adds a design
_memo: OrderedDict[tuple, np.ndarray] = OrderedDict()


def _key(name: str, arrays) -> tuple:
    parts = []
    for a in arrays:
        a = np.asarray(a)  # (a layout is part of the key: a solve may round by it)
        layout = (a.flags.c_contiguous, a.flags.f_contiguous)
        parts.append((a.shape, a.dtype.str, layout, a.tobytes()))
    return (name, *parts)


def cache_dir() -> Path:
    """Where solved designs are kept on disk (beside numba's compiled kernels)."""
    numba_dir = os.environ.get("NUMBA_CACHE_DIR")
    root = Path(numba_dir) if numba_dir else Path(__file__).resolve().parent / "__pycache__"
    return root / "tandem-design"


BLAS_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def solver_context() -> tuple:
    """What besides the inputs changes a solve's last bits: library versions, the machine, and
    the BLAS thread count (its variables, else the CPU count OpenBLAS defaults to; measured:
    1 and 2 threads give different bits). A process with other values solves for itself."""
    threads = tuple(os.environ.get(v) for v in BLAS_THREAD_VARIABLES)
    return (np.__version__, scipy.__version__, platform.machine(), os.cpu_count(), threads)


def _disk_path(key: tuple) -> Path:
    digest = hashlib.sha256(repr(solver_context()).encode())
    for part in key[1:]:
        digest.update(repr(part[:3]).encode())
        digest.update(part[3])
    return cache_dir() / f"{key[0]}-{digest.hexdigest()[:32]}.npy"


def _from_disk(path: Path) -> np.ndarray | None:
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError):
        return None


def _to_disk(path: Path, value: np.ndarray) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            np.save(fh, value, allow_pickle=False)
        os.replace(tmp, path)
        kept = sorted(path.parent.glob("*.npy"), key=lambda f: f.stat().st_mtime)
        for old in kept[: max(0, len(kept) - MAX_DISK_ENTRIES)]:
            old.unlink(missing_ok=True)
    except OSError:  # (another process may remove a file meanwhile)
        pass


def memoized(name: str, solve: Callable[..., np.ndarray], *arrays) -> np.ndarray:
    """``solve(*arrays)`` (an array) for these exact ``arrays``, from memory, from disk, or
    solved and kept; ``name`` names the solve (its inputs must say everything it depends on)."""
    key = _key(name, arrays)
    hit = _memo.get(key)
    if hit is None:
        path = _disk_path(key)
        hit = _from_disk(path)
        if hit is None:
            hit = np.asarray(solve(*arrays)).copy(order="K")  # (its memory layout kept)
            _to_disk(path, hit)
        _memo[key] = hit
        if len(_memo) > MAX_ENTRIES:
            _memo.popitem(last=False)
    else:
        _memo.move_to_end(key)
    return hit.copy(order="K")


def code_digest(*sources: Path) -> np.ndarray:
    """The SHA-256 (32,) uint8 of these source files' bytes: the input of a memoized solve that
    says which code made its bits (an edit of that code solves again)."""
    digest = hashlib.sha256()
    for source in sources:
        digest.update(Path(source).read_bytes())
    return np.frombuffer(digest.digest(), dtype=np.uint8)


def expm(m) -> np.ndarray:
    """:func:`scipy.linalg.expm` of the square matrix ``m``, memoized."""
    from scipy import linalg  # (imported on a miss only: a start from the disk needs none)

    return memoized("expm", linalg.expm, m)


def solve_discrete_are(a, b, q, r) -> np.ndarray:
    """:func:`scipy.linalg.solve_discrete_are` (P (n, n) of A (n, n), B (n, m), Q, R),
    memoized."""
    from scipy import linalg

    return memoized("dare", linalg.solve_discrete_are, a, b, q, r)
