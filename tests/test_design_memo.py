"""flight/design_memo.py: memoized expm and DARE give scipy's arrays bit for bit, from memory
and from disk, as copies, and solve anew for any other input."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import linalg

from common.vehicle import load_vehicle
from flight import design_memo, trim  # (numba reads its cache dir at import: before fixtures)


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(design_memo, "_memo", type(design_memo._memo)())
    return tmp_path / "tandem-design"


def _system(seed: int):
    rng = np.random.default_rng(seed)
    a = 0.5 * rng.standard_normal((6, 6))
    b = rng.standard_normal((6, 2))
    return a, b, np.diag(rng.uniform(1, 2, 6)), np.diag(rng.uniform(1, 2, 2))


def test_expm_and_dare_are_scipys_bit_for_bit_from_memory_and_from_disk(fresh_cache):
    a, b, q, r = _system(1)
    want_e, want_p = linalg.expm(a), linalg.solve_discrete_are(a, b, q, r)
    first_e, first_p = design_memo.expm(a), design_memo.solve_discrete_are(a, b, q, r)
    assert len(list(fresh_cache.glob("*.npy"))) == 2  # solved once, kept on disk
    first_e[0, 0] = 99.0  # a copy: the memo is not changed through it
    again_e = design_memo.expm(a)
    assert again_e.tobytes() == want_e.tobytes() and first_p.tobytes() == want_p.tobytes()
    design_memo._memo.clear()  # a new process: from disk
    disk_p = design_memo.solve_discrete_are(a, b, q, r)
    assert disk_p.tobytes() == want_p.tobytes() and disk_p.flags.c_contiguous


def test_another_input_is_solved_anew_and_a_layout_is_kept(fresh_cache):
    a, b, q, r = _system(2)
    e = design_memo.expm(a)
    other = design_memo.expm(a + 1e-12)  # one ulp-scale change: another key
    assert other.tobytes() == linalg.expm(a + 1e-12).tobytes() != e.tobytes()
    f = np.asfortranarray(a)
    assert design_memo.expm(f).tobytes() == linalg.expm(f).tobytes()


def test_an_unwritable_cache_is_skipped(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(blocker))
    monkeypatch.setattr(design_memo, "_memo", type(design_memo._memo)())
    a, *_ = _system(3)
    assert design_memo.expm(a).tobytes() == linalg.expm(a).tobytes()


def test_the_disk_keeps_at_most_its_entries(fresh_cache, monkeypatch):
    monkeypatch.setattr(design_memo, "MAX_DISK_ENTRIES", 3)
    for seed in range(5):
        design_memo.expm(_system(10 + seed)[0])
    assert len(list(fresh_cache.glob("*.npy"))) == 3


def test_another_blas_thread_count_does_not_read_this_ones_solves(fresh_cache, monkeypatch):
    """1 and 2 BLAS threads give different last bits: a process set up otherwise solves anew."""
    a, *_ = _system(4)
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "1")
    design_memo.expm(a)
    design_memo._memo.clear()  # a new process, with another thread count
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
    design_memo.expm(a)
    assert len(list(fresh_cache.glob("*.npy"))) == 2


def test_the_trim_is_its_solve_bit_for_bit_from_disk_and_another_vehicle_solves_anew(
    fresh_cache, monkeypatch
):
    """From the disk the trim is not solved (nor scipy.optimize imported: 0.17 s of
    tandem-fc's start)."""
    vehicle = load_vehicle()
    want = trim._solved(vehicle, np.pi / 2, (np.pi / 4, -np.pi / 4))
    first = trim.solve_trim(vehicle)
    design_memo._memo.clear()  # a new process: from disk
    solve = trim._solved
    monkeypatch.setattr(trim, "_solved", lambda *a: pytest.fail("solved again"))
    again = trim.solve_trim(vehicle)
    monkeypatch.setattr(trim, "_solved", solve)
    for t in (first, again):
        got = np.concatenate([t.q, t.u, [t.residual]])
        assert got.tobytes() == want.tobytes()
        assert t.x.tobytes() == trim.join_state(t.q, np.zeros(trim.N_Q)).tobytes()
    assert t.residual < 1e-9
    other = trim.solve_trim(vehicle, beta_rad=(np.pi / 4 + 0.01, -np.pi / 4 - 0.01))
    assert other.u.tobytes() != first.u.tobytes() and other.residual < 1e-9
    assert len(list(fresh_cache.glob("trim-*.npy"))) == 2
