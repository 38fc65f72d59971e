"""flight/design_memo.py: memoized expm and DARE give scipy's arrays bit for bit, from memory
and from disk, as copies, and solve anew for any other input; the trim, the model's Jacobians
and the force map are their solves' bits, and a lockstep fc started from them imports no numba."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy import linalg

from common.vehicle import load_vehicle
from flight import design_memo, force_observer, linearize, trim
from flight import model_kernels as _kernels  # noqa: F401 (numba: before the fixtures' cache dir)
from flight.model import PaperModel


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


def test_the_jacobians_and_the_force_map_are_their_solves_bit_for_bit(fresh_cache):
    vehicle = load_vehicle()
    t = trim.solve_trim(vehicle)
    want_a, want_b = linearize.linearize(PaperModel(vehicle), t)
    dm = linearize.discrete_model(vehicle, 0.2)
    want_g = force_observer._solved_force_map(dm, PaperModel(vehicle))
    for _ in range(2):  # solved, then from the disk (a new process)
        dm = linearize.discrete_model(vehicle, 0.2)
        assert dm.Ac.tobytes() == want_a.tobytes() and dm.Bc.tobytes() == want_b.tobytes()
        assert dm.Ac.flags.c_contiguous and dm.Bc.flags.c_contiguous
        assert force_observer.force_map(dm, vehicle).tobytes() == want_g.tobytes()
        design_memo._memo.clear()
    assert {p.name.split("-")[0] for p in fresh_cache.glob("*.npy")} >= {"linearize", "force_map"}


FC_BUILD = """
import sys
from flight.run import build_flight_node
from messages.memory_bus import MemoryNetwork
build_flight_node(None, MemoryNetwork().bus(1, 1), mode=sys.argv[1])
print(" ".join(sorted({m.split(".")[0] for m in sys.modules} & {"numba", "flight.ekf"})))
"""


@pytest.mark.parametrize(("mode", "imported"), [("lockstep", ""), ("realtime", "numba")])
def test_a_truth_fed_lockstep_fc_from_the_memo_imports_no_numba(mode, imported):
    """The lockstep fc on the truth makes no nonlinear model (its Jacobians, trim and force
    map come from the memo): numba's import (~0.3 s) is not in its start; in real time it
    predicts with the model and loads its kernels before flying."""
    for _ in range(2):  # the first may solve and fill the memo (as a fc's first start does)
        out = subprocess.run(
            [sys.executable, "-c", FC_BUILD, mode], capture_output=True, text=True,
            timeout=300, check=True,
        )  # fmt: skip
    assert out.stdout.split() == imported.split()
