"""TANDEM_TRUTH_SAMPLES and TANDEM_PLANT in both directions (sim encodes, ground decodes).

Truth samples: consecutive samples at a fixed period, up to 8 per message, payload position
(m, world z up) and cable angles [alpha1, beta1, alpha2, beta2] (rad, paper eq. 1). The plant:
the vehicle and disturbances the simulator integrates, as a plain dict for reports.
"""

from __future__ import annotations

import numpy as np

from messages.dialect import mavlink as mav

SAMPLES_PER_MESSAGE = 8
PLANT_FIELDS = (
    "quad_mass", "payload_mass", "inertia", "cable_length", "thrust_coefficient",
    "horizontal_coefficient", "arm_length", "gravity", "motor_time_constant", "wind_payload",
    "wind_quad", "gust_std", "gust_time_constant", "gust_seed", "physics_rate",
)  # fmt: skip


def encode_truth_samples(time_s, payload_pos, cable_angles, period_us: int) -> list:
    """Messages for samples at ``time_s`` (K,) s, ``payload_pos`` (K, 3), ``cable_angles`` (K, 4)."""
    time_s = np.asarray(time_s, float)
    payload_pos = np.asarray(payload_pos, float).reshape(-1, 3)
    cable_angles = np.asarray(cable_angles, float).reshape(-1, 4)
    out = []
    for start in range(0, len(time_s), SAMPLES_PER_MESSAGE):
        stop = min(len(time_s), start + SAMPLES_PER_MESSAGE)
        count = stop - start
        pos = np.zeros(3 * SAMPLES_PER_MESSAGE)
        ang = np.zeros(4 * SAMPLES_PER_MESSAGE)
        pos[: 3 * count] = payload_pos[start:stop].ravel()
        ang[: 4 * count] = cable_angles[start:stop].ravel()
        out.append(
            mav.MAVLink_tandem_truth_samples_message(
                time_usec=round(time_s[start] * 1e6),
                period_us=int(period_us),
                count=count,
                payload_pos=pos.tolist(),
                cable_angles=ang.tolist(),
            )
        )
    return out


def decode_truth_samples(msg) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(time_s (n,), payload_pos (n, 3) m, cable_angles (n, 4) rad) of one message; a count
    above 8 is clipped to 8."""
    n = min(int(msg.count), SAMPLES_PER_MESSAGE)
    t = (int(msg.time_usec) + np.arange(n) * int(msg.period_us)) * 1e-6
    pos = np.asarray(msg.payload_pos, float)[: 3 * n].reshape(n, 3)
    ang = np.asarray(msg.cable_angles, float)[: 4 * n].reshape(n, 4)
    return t, pos, ang


def decode_plant(msg) -> dict:
    """TANDEM_PLANT as {field: value} (arrays as lists), JSON-ready."""
    out = {}
    for name in PLANT_FIELDS:
        v = getattr(msg, name)
        out[name] = [float(x) for x in v] if isinstance(v, list | tuple) else v
    return out
