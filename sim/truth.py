"""The simulator's announcements for honest metrics: truth samples and the plant it integrates.

Pure: builds TANDEM_TRUTH_SAMPLES / TANDEM_PLANT messages (messages.truth) and holds the
lockstep samples not yet sent (:class:`TruthBuffer`); publishes nothing.
"""

from __future__ import annotations

import numpy as np

from messages.dialect import mavlink as mav
from messages.state import cable_angles
from messages.truth import SAMPLES_PER_MESSAGE, encode_truth_samples
from sim.plant import TruthSamples


def truth_messages(samples, period_us: int) -> list:
    """TANDEM_TRUTH_SAMPLES for sim.plant.TruthSamples ``samples`` (none if empty)."""
    if len(samples.time_s) == 0:
        return []
    alpha, beta = cable_angles(samples.quad_pos, samples.payload_pos)  # (K, 2) each
    angles = np.stack([alpha[:, 0], beta[:, 0], alpha[:, 1], beta[:, 1]], axis=1)
    return encode_truth_samples(samples.time_s, samples.payload_pos, angles, period_us)


def plant_message(plant, time_usec: int):
    """TANDEM_PLANT for sim.plant.Plant ``plant``: its params and its physics/disturbances."""
    p, cfg = plant.params, plant.config
    d = cfg.disturbances
    return mav.MAVLink_tandem_plant_message(
        time_usec=int(time_usec),
        quad_mass=list(p.quad_mass),
        payload_mass=p.payload_mass,
        inertia=list(p.inertia),
        cable_length=p.cable_length,
        thrust_coefficient=p.thrust_coefficient,
        horizontal_coefficient=p.horizontal_coefficient,
        arm_length=p.arm_length,
        gravity=p.gravity,
        motor_time_constant=cfg.physics.motor_time_constant_s,
        wind_payload=list(d.wind_force_payload_n),
        wind_quad=list(d.wind_force_quad_n),
        gust_std=d.gust_force_std_n,
        gust_time_constant=d.gust_time_constant_s,
        gust_seed=d.gust_seed,
        physics_rate=cfg.physics.physics_rate_hz,
    )


class TruthBuffer:
    """Lockstep truth samples not yet published. During a mission they go out in full
    TANDEM_TRUTH_SAMPLES (8 samples each: 1.25 frames per 10-sample tick instead of 2, the
    same samples); :meth:`take` with ``full_only=False`` empties it."""

    def __init__(self) -> None:
        self._parts: list[TruthSamples] = []

    def add(self, samples: TruthSamples) -> None:
        self._parts.append(samples)

    def take(self, full_only: bool) -> TruthSamples | None:
        """The oldest samples to publish now (all, or whole frames only); None if none."""
        if not self._parts:
            return None
        t = np.concatenate([p.time_s for p in self._parts])
        n = len(t) - len(t) % SAMPLES_PER_MESSAGE if full_only else len(t)
        if n == 0:
            return None
        pos = np.concatenate([p.payload_pos for p in self._parts])
        quads = np.concatenate([p.quad_pos for p in self._parts])
        self._parts = [TruthSamples(t[n:], pos[n:], quads[n:])] if n < len(t) else []
        return TruthSamples(t[:n], pos[:n], quads[:n])
