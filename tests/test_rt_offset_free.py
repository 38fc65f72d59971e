"""Real-time offset-free: the state the fc solves for is predicted over the command's lead with
the law's own model (the offset-free MPC's linear model plus its disturbance estimate), not the
nominal one alone (issue 10: 85 mm offset in ``up --realtime``, payload x1.2 + 1 N wind).

In process: closed forms of the prediction, and the real-time schedule emulated by
tests/inprocess_loop.py (``lead_s``: each command applies on the 0.2 s grid, the state it
answers is the plant's that long before, predicted by CommandSchedule.predict_to)."""

from __future__ import annotations

import numpy as np
import pytest

from common.vehicle import load_vehicle
from flight.config import load_controller_config
from flight.laws import build_laws
from flight.linearize import discrete_model, discretize
from flight.model import X_PAYLOAD_POS, X_PAYLOAD_VEL
from flight.observer import rate_rows
from flight.rt_schedule import CommandSchedule
from tests.inprocess_loop import fly

HEAVY_AND_WINDY = {
    "plant": {"payload_mass": 1.2},
    "disturbances": {"wind_force_payload_n": (0.5, 0.0, 0.0)},
}
LEAD_S = 0.1  # the real-time lead: min lead 0.08 s + one 50 Hz state interval


@pytest.fixture(scope="module")
def model():
    vehicle = load_vehicle()
    return vehicle, discrete_model(vehicle, 0.2)


def _laws(model, preset=None):
    vehicle, dm = model
    return build_laws(dm, load_controller_config(preset=preset), vehicle)


def test_prediction_of_a_payload_acceleration_is_the_closed_form(model):
    """From trim with trim rotor speeds, an estimated constant acceleration a on the payload's
    x row moves the payload by a t^2 / 2 and nothing else (the model is translation
    invariant): the offset-free law's predictor over 0.1 s, as the schedule replays it."""
    _, dm = model
    law = _laws(model)["mpc"]
    a = 1.5  # m/s^2
    law.mpc.observer.estimate = np.zeros(13)
    law.mpc.observer.estimate[0] = a
    schedule = CommandSchedule(0.2, 0.08, lambda x, u, t: pytest.fail("nominal predictor used"))
    schedule.record(0, dm.trim.u, 0)
    t_us = 100_000
    x = schedule.predict_to(dm.trim.x, 0, t_us, law.predictor)
    t = t_us * 1e-6
    expected = dm.trim.x.copy()
    expected[X_PAYLOAD_POS[0]] += a * t**2 / 2
    expected[X_PAYLOAD_VEL[0]] += a * t
    np.testing.assert_allclose(x, expected, atol=1e-12)


def test_prediction_replays_held_commands_on_the_law_model(model):
    """Over a lead that spans a command change the prediction is the linear model stepped
    piecewise with each command held, the disturbance acting throughout: the same as one
    exact ZOH per piece computed here, and as one piece when the two commands are equal."""
    _, dm = model
    law = _laws(model)["mpc"]
    rng = np.random.default_rng(3)
    law.mpc.observer.estimate = rng.normal(0, 0.3, 13)
    x0 = dm.trim.x + rng.normal(0, 1e-2, 26)
    u1, u2 = dm.trim.u + rng.normal(0, 5, 8), dm.trim.u + rng.normal(0, 5, 8)
    schedule = CommandSchedule(0.2, 0.08, lambda x, u, t: pytest.fail("nominal predictor used"))
    schedule.record(0, u1, 0)
    schedule.record(200_000, u2, 120_000)
    got = schedule.predict_to(x0, 150_000, 260_000, law.predictor)

    e = rate_rows(26)
    d = law.mpc.observer.estimate

    def piece(x, u, t):
        a, b = discretize(dm.Ac, np.hstack([dm.Bc, e]), t)
        return dm.trim.x + a @ (x - dm.trim.x) + b @ np.concatenate([u - dm.trim.u, d])

    np.testing.assert_allclose(got, piece(piece(x0, u1, 0.05), u2, 0.06), atol=1e-12)
    schedule.record(400_000, u2, 300_000)
    one = schedule.predict_to(got, 260_000, 380_000, law.predictor)
    two = law.predictor(law.predictor(got, u2, 0.05), u2, 0.07)
    np.testing.assert_allclose(one, two, atol=1e-12)


def test_laws_without_a_disturbance_model_keep_the_nominal_predictor(model):
    """LQR and the paper's MPC have no predictor: the fc's nominal one stays (unchanged)."""
    assert _laws(model)["lqr"].predictor is None
    paper = _laws(model, preset="paper")
    assert paper["mpc"].predictor is None and paper["lqr"].predictor is None


def test_realtime_hover_with_heavier_payload_and_wind_has_no_steady_offset():
    """0.1 s lead, payload x1.2 + 0.5 N wind: the law's model leaves 0.2 mm, the nominal
    predictor (the fc before) 39 mm (with 1 N: 2.4 mm in a limit cycle of the hover / 67 mm)."""
    robust = fly("hover", duration_s=20.0, lead_s=LEAD_S, **HEAVY_AND_WINDY)
    nominal = fly("hover", duration_s=20.0, lead_s=LEAD_S, rt_model=False, **HEAVY_AND_WINDY)
    print(
        f"mean offset {robust.mean_offset_m * 1e3:.2f} mm, "
        f"{nominal.mean_offset_m * 1e3:.1f} mm with the nominal prediction"
    )
    assert robust.completed and nominal.completed
    assert robust.mean_offset_m <= 2e-3
    assert nominal.mean_offset_m > 20e-3
