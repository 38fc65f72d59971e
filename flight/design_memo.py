"""Memoized design solves for a tandem-fc that builds its node again for each case of a warm
campaign stack (MAV_CMD_TANDEM_LOAD_CASE): scipy's matrix exponential and discrete Riccati
solution, keyed by the exact bytes of their inputs. A case whose model, rates and weights are
unchanged gets the arrays a fresh process computes, bit for bit (a copy of them), without the
solves; any other case computes them as before. Everything with state (warm starts,
observers, solvers, integrators) is still built new: only pure results are kept."""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable

import numpy as np
from scipy import linalg

MAX_ENTRIES = 128  # results kept (LRU): a design has a few dozen
_memo: OrderedDict[tuple, np.ndarray] = OrderedDict()


def _key(name: str, arrays) -> tuple:
    parts = []
    for a in arrays:
        a = np.asarray(a)
        parts.append((a.shape, a.dtype.str, a.tobytes()))
    return (name, *parts)


def _memoized(name: str, solve: Callable[..., np.ndarray], *arrays) -> np.ndarray:
    key = _key(name, arrays)
    hit = _memo.get(key)
    if hit is None:
        hit = np.asarray(solve(*arrays)).copy(order="K")  # (its memory layout kept)
        _memo[key] = hit
        if len(_memo) > MAX_ENTRIES:
            _memo.popitem(last=False)
    else:
        _memo.move_to_end(key)
    return hit.copy(order="K")


def expm(m) -> np.ndarray:
    """:func:`scipy.linalg.expm` of the square matrix ``m``, memoized."""
    return _memoized("expm", linalg.expm, m)


def solve_discrete_are(a, b, q, r) -> np.ndarray:
    """:func:`scipy.linalg.solve_discrete_are` (P (n, n) of A (n, n), B (n, m), Q, R),
    memoized."""
    return _memoized("dare", linalg.solve_discrete_are, a, b, q, r)
