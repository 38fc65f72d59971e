"""flight.estimator.paper_state's angles are messages.state's (the vectorized geometry the
recorder, the report and the summary use) to the bit, on random states: the fc's scalar path
must not move a flight by one ulp (numpy's arctan2 / arcsin and libm's differ in the last bit)."""

import numpy as np

from flight.estimator import paper_state
from flight.model import X_INDEX
from messages.state import cable_angles, euler_zyx

ANGLES = ("alpha", "beta", "phi", "theta", "psi")


def test_the_angles_are_the_vectorized_geometrys_to_the_bit():
    rng = np.random.default_rng(7)
    for _ in range(3000):
        quad_pos = rng.normal(size=(2, 3)) + [[0.5, -0.7, 1.0], [-0.5, 0.7, 1.0]]
        payload = rng.normal(size=3) * 0.1
        quats = rng.normal(size=(2, 4)).astype(np.float32).astype(float)  # not unit: normalized
        x = paper_state(quad_pos, rng.normal(size=(2, 3)), quats, rng.normal(size=(2, 3)),
                        payload, rng.normal(size=3))  # fmt: skip
        alpha, beta = cable_angles(quad_pos, payload)
        euler = euler_zyx(quats)
        for k in (1, 2):
            want = (alpha[k - 1], beta[k - 1], *euler[k - 1])
            got = tuple(x[X_INDEX[f"{name}{k}"]] for name in ANGLES)
            assert got == want  # exactly
