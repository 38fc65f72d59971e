"""Unilateral cables of the simulator: conservation while taut, slack and inelastic re-taut.

Acceptance 1 uses a free-falling, spinning system with the rotors off: in uniform gravity
the relative motion is that of a gravity-free system, and the spin (about the axis normal
to the quads' plane, plus an out-of-plane swing of the payload and tumbling quads) keeps
both cables taut by centrifugal tension. Acceptance 2 gives the quads an inward velocity
in free fall: the cables go slack, the relative motion is then straight-line, so the
re-taut time and the energy lost in the plastic impact have closed forms.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from common.vehicle import load_vehicle
from sim import layout as L
from sim.cables import cable_matrix, retaut_impulse, solve_lcp2
from sim.config import load_sim_config
from sim.plant import Plant

VEHICLE = load_vehicle()


def free_plant() -> Plant:
    """A plant whose divergence limits never trigger (tumbling, free fall)."""
    cfg = load_sim_config()
    wide = dataclasses.replace(
        cfg.divergence,
        max_tilt_deg=180.0,
        max_cable_beta_deg=90.0,
        geofence_min_m=(-1e4,) * 3,
        geofence_max_m=(1e4,) * 3,
    )
    return Plant(VEHICLE, dataclasses.replace(cfg, divergence=wide))


def masses() -> np.ndarray:
    return np.array([VEHICLE.quad_mass, VEHICLE.quad_mass, VEHICLE.payload_mass])


def cable_lengths(s) -> np.ndarray:
    return np.linalg.norm(s.quad_pos - s.payload_pos, axis=1)


def test_taut_spin_conserves_energy_and_cable_length():
    plant = free_plant()
    s0 = plant.state()
    r = np.vstack([s0.quad_pos, s0.payload_pos])
    centre = masses() @ r / masses().sum()
    vel = np.cross([0.0, 2.0, 0.0], r - centre)  # spin about y (normal to the quads' plane)
    vel[2, 1] += 0.3  # lateral swing of the payload
    rates = np.array([[0.3, -0.2, 0.5], [-0.4, 0.1, 0.2]])
    plant.set_state(
        dataclasses.replace(
            s0,
            quad_vel=vel[:2],
            payload_vel=vel[2],
            quad_rates=rates,
            rotor_speed=np.zeros(8),
        )
    )
    e0 = plant.energy()
    energy_err = length_err = 0.0
    for _ in range(100):
        assert plant.advance(0.1) is None
        s = plant.state()
        assert s.cable_taut.all() and (s.cable_tension > 0.05).all()
        energy_err = max(energy_err, abs(plant.energy() - e0))
        length_err = max(length_err, np.abs(cable_lengths(s) - VEHICLE.cable_length).max())
    assert s.time_s == pytest.approx(10.0)
    assert s.payload_pos[2] < -400.0  # it really fell for 10 s
    assert energy_err <= 1e-6 * abs(e0)
    assert length_err <= 1e-6


def test_slack_then_retaut_conserves_momentum_and_loses_the_impact_energy():
    plant = free_plant()
    s0 = plant.state()
    rho = s0.quad_pos - s0.payload_pos  # unit (Lr = 1)
    inward = 0.1
    tangential = np.array([[0.0, 0.4, 0.0], [0.0, -0.3, 0.0]])
    plant.set_state(
        dataclasses.replace(s0, quad_vel=tangential - inward * rho, rotor_speed=np.zeros(8))
    )
    m_total = masses().sum()
    p0 = plant.momentum()
    s = plant.state()
    assert not s.cable_taut.any() and (s.cable_tension == 0.0).all()
    # Straight-line relative motion: |d(t)| = Lr again at t* = 2 inward Lr / |v|^2.
    t_retaut = 2.0 * inward * VEHICLE.cable_length / (0.4**2 + inward**2)
    mu = VEHICLE.quad_mass * VEHICLE.payload_mass / (VEHICLE.quad_mass + VEHICLE.payload_mass)
    impact_loss = 0.5 * mu * inward**2  # plastic impact of quad 1 and the free payload
    energy = plant.energy()
    taut_before = s.cable_taut
    retauts = []
    for _ in range(2500):
        plant.advance(plant.step_s)
        s = plant.state()
        expected_p = p0 + np.array([0.0, 0.0, -m_total * VEHICLE.gravity * s.time_s])
        assert np.abs(plant.momentum() - expected_p).max() <= 1e-9
        new_energy = plant.energy()
        assert new_energy <= energy + 1e-12
        became_taut = s.cable_taut & ~taut_before
        if became_taut.any():
            retauts.append((s.time_s, int(np.argmax(became_taut)), energy - new_energy))
        energy, taut_before = new_energy, s.cable_taut
    assert len(retauts) == 2 and s.cable_taut.all()
    time_1, cable_1, loss_1 = retauts[0]
    assert cable_1 == 0
    assert t_retaut <= time_1 < t_retaut + plant.step_s
    assert loss_1 == pytest.approx(impact_loss, abs=1e-9)
    assert retauts[1][1] == 1 and retauts[1][2] > 1e-4  # cable 2 snaps taut later, losing energy
    assert np.abs(cable_lengths(s) - VEHICLE.cable_length).max() <= 1e-9


def random_state(rng) -> np.ndarray:
    x = rng.normal(size=L.NX)
    for k in range(2):  # cables exactly at length
        u = rng.normal(size=3)
        x[L.POS[k] : L.POS[k] + 3] = x[L.POS[2] : L.POS[2] + 3] + u / np.linalg.norm(u)
    return x


def kinetic(x) -> float:
    m = masses()
    return sum(
        0.5 * m[b] * x[L.VEL[b] : L.VEL[b] + 3] @ x[L.VEL[b] : L.VEL[b] + 3] for b in range(3)
    )


def momentum(x) -> np.ndarray:
    m = masses()
    return sum(m[b] * x[L.VEL[b] : L.VEL[b] + 3] for b in range(3))


def radial_rates(x) -> np.ndarray:
    out = np.zeros(2)
    for k in range(2):
        d = x[L.POS[k] : L.POS[k] + 3] - x[L.POS[2] : L.POS[2] + 3]
        out[k] = d @ (x[L.VEL[k] : L.VEL[k] + 3] - x[L.VEL[2] : L.VEL[2] + 3])
    return out


@pytest.mark.parametrize("seed", range(20))
def test_impulse_is_plastic_momentum_conserving_and_never_pushes(seed):
    rng = np.random.default_rng(seed)
    x = random_state(rng)
    before = x.copy()
    lam = np.zeros(2)
    taut = np.array([True, True])
    retaut_impulse(
        x, taut, VEHICLE.quad_mass, VEHICLE.quad_mass, VEHICLE.payload_mass, L.POS, L.VEL, lam
    )
    assert (lam >= 0).all()
    np.testing.assert_allclose(momentum(x), momentum(before), atol=1e-13)
    # Energy lost equals lam^T A lam / 2 (complementarity), never negative.
    d = np.stack(
        [before[L.POS[k] : L.POS[k] + 3] - before[L.POS[2] : L.POS[2] + 3] for k in range(2)]
    )
    a = cable_matrix(d, VEHICLE.quad_mass, VEHICLE.quad_mass, VEHICLE.payload_mass)
    assert kinetic(before) - kinetic(x) == pytest.approx(0.5 * lam @ a @ lam, abs=1e-12)
    rates = radial_rates(x)
    assert (rates <= 1e-12).all()  # nothing separates after the impact
    assert np.allclose(rates[lam > 0], 0.0, atol=1e-12)  # impulsed cables end at rest
    untouched = radial_rates(before) <= 0
    if untouched.all():
        assert (lam == 0).all()


@pytest.mark.parametrize("seed", range(50))
def test_lcp_solution_is_complementary(seed):
    rng = np.random.default_rng(seed)
    g = rng.normal(size=(2, 2))
    a = g @ g.T + 0.1 * np.eye(2)
    b = rng.normal(size=2)
    allowed = rng.random(2) < 0.8
    lam = np.array(solve_lcp2(a[0, 0], a[0, 1], a[1, 1], b[0], b[1], allowed[0], allowed[1]))
    w = b - a @ lam
    assert (lam >= 0).all() and (lam[~allowed] == 0).all()
    assert (w[allowed] <= 1e-12).all()
    assert np.abs(lam * w).max() <= 1e-12


def test_powered_dive_slackens_and_retautens_the_cables():
    """At trim thrust the quads dive at 0.5 m/s: the cables go slack, the surplus thrust
    (it was holding the payload) brings the quads back up and the cables snap taut.
    While slack, equal rotors give no torque, so each quad's acceleration relative to the
    free-falling payload is constant: the re-taut time is a root of |d(t)| = Lr."""
    plant = Plant(VEHICLE, load_sim_config())
    s0 = plant.state()
    dive = np.array([0.0, 0.0, -0.5])
    plant.set_state(dataclasses.replace(s0, quad_vel=np.array([dive, dive])))
    d0 = s0.quad_pos[0] - s0.payload_pos
    rho = d0 / np.linalg.norm(d0)
    a_rel = s0.cable_tension[0] * rho / VEHICLE.quad_mass + [0, 0, VEHICLE.gravity]
    # |d0 + v t + a t^2 / 2|^2 - Lr^2 = 0, a quartic in t
    quartic = np.polynomial.Polynomial(
        [d0 @ d0 - VEHICLE.cable_length**2, 2 * d0 @ dive, dive @ dive + d0 @ a_rel,
         dive @ a_rel, a_rel @ a_rel / 4]
    )  # fmt: skip
    t_retaut = min(r.real for r in quartic.roots() if abs(r.imag) < 1e-12 and r.real > 1e-6)
    taut = []
    for _ in range(300):
        assert plant.advance(plant.step_s) is None
        s = plant.state()
        taut.append(bool(s.cable_taut.all()))
        assert (s.cable_tension >= 0).all() and (s.cable_tension[~s.cable_taut] == 0).all()
        assert (cable_lengths(s) <= VEHICLE.cable_length + 1e-9).all()
    assert not taut[0] and taut[-1]
    t_taut = (taut.index(True) + 1) * plant.step_s
    assert t_retaut <= t_taut < t_retaut + plant.step_s
