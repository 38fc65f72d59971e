"""The simulator's sensor models: each quad's IMU and motion capture (pure: no I/O, no clock).

Fed with the plant's state at the IMU's sample instants (:meth:`sim.plant.Plant.
advance_recorded`: the absolute grid j / rate_hz of sim time, so how the physics is split does
not matter), they return the frames of :mod:`messages.sensors`. Configured by sim.toml
[sensors] (:class:`sim.config.SensorsConfig`); seeded: every stream is a numpy Generator of
(seed, stream), restarted by :meth:`SensorSuite.reset`, and each sample or frame draws a fixed
count of numbers, so a run gives the same frames for the same seed whatever its batches.

IMU (:class:`Imu`), per quad and per axis, at sample j (dt = 1 / rate_hz):
    bias_j  = bias_{j-1} + random_walk * sqrt(dt) * n1_j     (bias_0: N(0, turn_on^2), at reset)
    gyro_j  = omega_body_j + gyro_bias_j + gyro_density * sqrt(rate_hz) * n2_j
    accel_j = R_j^T (a_world_j + g e_z) + accel_bias_j + accel_density * sqrt(rate_hz) * n3_j
with omega the true body rates (FLU), R body (FLU) -> world, a_world the true acceleration:
the accelerometer measures specific force, +g on body z for a level quad at rest.

Motion capture (:class:`Mocap`), one frame per capture instant k / mocap rate_hz (on the IMU
grid): each quad's position (+ N(0, std^2) per axis) and attitude (q (x) exp(delta / 2),
delta ~ N(0, std^2) per body axis), the payload marker's position; a body in a dropout
(scheduled: every body; random: per body, started with dropout_probability per frame, lasting
dropout_length_s) or without a marker is not visible (NaN, bit clear); a visible position is
an outlier (off by outlier_size_m in a random direction) with outlier_probability. Frames are
delivered latency_s after their capture (:class:`SensorSuite`).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from messages.sensors import ImuSample, MocapFrame

STREAM_IMU = (0, 1)  # quad 1, quad 2
STREAM_MOCAP = 2
STREAM_PARKED = 3  # frames of the parked pose (WAITING): their own stream, any number of them
STREAM_MOCAP_EVENTS = 4  # the uniforms deciding the motion capture's dropouts and outliers


def _rng(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), stream])


def rotate_to_body(q_wxyz: np.ndarray, v_world: np.ndarray) -> np.ndarray:
    """R^T v: world vectors (..., 3) in the body frame of attitudes q (..., 4) (wxyz,
    body -> world; normalised here)."""
    q = np.asarray(q_wxyz, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, u = q[..., :1], q[..., 1:]
    v = np.asarray(v_world, dtype=float)
    uv = np.cross(u, v)
    return v - 2.0 * w * uv + 2.0 * np.cross(u, uv)


def perturb_attitude(q_wxyz: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """q (x) exp(rotation / 2): attitudes (..., 4) wxyz turned by body-frame rotation vectors
    (..., 3) rad; unit quaternions out."""
    q = np.asarray(q_wxyz, dtype=float)
    r = np.asarray(rotation, dtype=float)
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    half = 0.5 * angle
    scale = np.where(angle > 0.0, np.sin(half) / np.where(angle > 0.0, angle, 1.0), 0.5)
    dw, dv = np.cos(half), scale * r
    w, v = q[..., :1], q[..., 1:]
    out = np.concatenate([w * dw - np.sum(v * dv, axis=-1, keepdims=True),
                          w * dv + dw * v + np.cross(v, dv)], axis=-1)  # fmt: skip
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


class Imu:
    """Both quads' IMUs (sim.config.ImuConfig); ``gravity`` m/s^2 (the plant's)."""

    def __init__(self, cfg, gravity: float, seed: int):
        self.cfg = cfg
        self.gravity = float(gravity)
        self.seed = int(seed)
        dt = 1.0 / cfg.rate_hz
        root_rate = float(np.sqrt(cfg.rate_hz))
        # per-sample std of the 12 draws of one quad's sample: gyro walk, gyro white,
        # accel walk, accel white (3 axes each)
        self._std = np.repeat(
            [cfg.gyro_random_walk * np.sqrt(dt), cfg.gyro_noise_density * root_rate,
             cfg.accel_random_walk * np.sqrt(dt), cfg.accel_noise_density * root_rate], 3
        )  # fmt: skip
        self.reset()

    def reset(self) -> None:
        """A fresh start: streams restarted, turn-on biases drawn anew."""
        c = self.cfg
        self._rngs = [_rng(self.seed, s) for s in STREAM_IMU]
        self.gyro_bias = np.zeros((2, 3))  # rad/s, FLU, current
        self.accel_bias = np.zeros((2, 3))  # m/s^2, FLU, current
        for k, rng in enumerate(self._rngs):
            z = rng.standard_normal(6)
            self.gyro_bias[k] = c.gyro_turn_on_bias * z[:3]
            self.accel_bias[k] = c.accel_turn_on_bias * z[3:]

    def measure(self, time_us, quad_q, quad_rates, quad_acc) -> list[ImuSample]:
        """Samples of both quads at K instants, in time order (quad 1 then quad 2 at each):
        ``time_us`` (K,) int, ``quad_q`` (K, 2, 4) wxyz body -> world, ``quad_rates`` (K, 2, 3)
        rad/s body FLU, ``quad_acc`` (K, 2, 3) m/s^2 world (true accelerations)."""
        time_us = np.asarray(time_us)
        n = len(time_us)
        if n == 0:
            return []
        specific = np.asarray(quad_acc, dtype=float).copy()
        specific[..., 2] += self.gravity
        accel_true = rotate_to_body(quad_q, specific)  # (K, 2, 3)
        gyro = np.empty((n, 2, 3))
        accel = np.empty((n, 2, 3))
        for k, rng in enumerate(self._rngs):
            z = rng.standard_normal((n, 12)) * self._std
            gyro_bias = np.cumsum(np.vstack([self.gyro_bias[k], z[:, 0:3]]), axis=0)[1:]
            accel_bias = np.cumsum(np.vstack([self.accel_bias[k], z[:, 6:9]]), axis=0)[1:]
            self.gyro_bias[k] = gyro_bias[-1]
            self.accel_bias[k] = accel_bias[-1]
            gyro[:, k] = np.asarray(quad_rates)[:, k] + gyro_bias + z[:, 3:6]
            accel[:, k] = accel_true[:, k] + accel_bias + z[:, 9:12]
        return [
            ImuSample(int(time_us[j]), k, accel[j, k], gyro[j, k]) for j in range(n) for k in (0, 1)
        ]


class Mocap:
    """Motion capture of both quads and the payload marker (sim.config.MocapConfig)."""

    def __init__(self, cfg, seed: int):
        self.cfg = cfg
        self.seed = int(seed)
        self.latency_us = round(cfg.latency_s * 1e6)
        self._length_us = round(cfg.dropout_length_s * 1e6)
        self._scheduled = [
            (round(start * 1e6), round((start + duration) * 1e6))
            for start, duration in cfg.dropouts
        ]
        self._pos_std = cfg.position_noise_std_m
        self._att_std = float(np.radians(cfg.attitude_noise_std_deg))
        self.reset()

    def reset(self) -> None:
        """A fresh start: streams restarted, no random dropout under way."""
        self._rng = _rng(self.seed, STREAM_MOCAP)
        self._urng = _rng(self.seed, STREAM_MOCAP_EVENTS)
        self._parked_rng = _rng(self.seed, STREAM_PARKED)
        self._dropout_until_us = np.full(3, np.iinfo(np.int64).min)

    def scheduled_dropout(self, time_us: int) -> bool:
        """True while a configured dropout ([start_s, duration_s)) covers ``time_us``."""
        return any(start <= time_us < end for start, end in self._scheduled)

    def capture(self, time_us, quad_pos, quad_q, payload_pos) -> list[MocapFrame]:
        """One frame per capture instant, in order: ``time_us`` (K,) int, ``quad_pos`` (K, 2, 3)
        m and ``quad_q`` (K, 2, 4) wxyz of the quads, ``payload_pos`` (K, 3) m (world z up).
        Each frame draws 24 normals (position 9, attitude 6, outlier direction 9) and 6
        uniforms (dropout start 3, outlier 3) from two streams: batches do not matter."""
        c = self.cfg
        times = np.asarray(time_us, dtype=np.int64).reshape(-1)
        k = len(times)
        if k == 0:
            return []
        n = self._rng.standard_normal((k, 24))
        u = self._urng.random((k, 6))
        visible = np.array([self._visible(t) for t in times.tolist()]).reshape(k, 3)
        if c.dropout_probability > 0.0:
            until = self._dropout_until_us
            for j, t in enumerate(times.tolist()):
                for b in range(3):
                    if not visible[j, b]:
                        continue
                    if t < until[b]:
                        visible[j, b] = False
                    elif u[j, b] < c.dropout_probability:
                        until[b] = t + self._length_us
                        visible[j, b] = False
        pos = np.concatenate(
            [np.asarray(quad_pos, dtype=float).reshape(k, 2, 3),
             np.asarray(payload_pos, dtype=float).reshape(k, 1, 3)], axis=1,
        ) + self._pos_std * n[:, :9].reshape(k, 3, 3)  # fmt: skip
        if c.outlier_probability > 0.0:
            d = n[:, 15:].reshape(k, 3, 3)
            unit = d / np.maximum(np.linalg.norm(d, axis=2, keepdims=True), 1e-12)
            hit = visible & (u[:, 3:] < c.outlier_probability)
            pos += c.outlier_size_m * unit * hit[..., None]
        q = perturb_attitude(
            np.asarray(quad_q, dtype=float).reshape(k, 2, 4),
            self._att_std * n[:, 9:15].reshape(k, 2, 3),
        )
        pos[~visible] = np.nan
        q[~visible[:, :2]] = np.nan
        return [MocapFrame(int(t), pos[j], q[j], visible[j]) for j, t in enumerate(times.tolist())]

    def parked(self, time_us: int, quad_pos, quad_q, payload_pos) -> MocapFrame:
        """A frame of the parked pose (WAITING: sim time stands still) from its own stream:
        noise and the scheduled dropouts, no random dropout or outlier; as many as asked for
        without touching the flight's streams."""
        n = self._parked_rng.standard_normal(15)
        visible = np.array(self._visible(int(time_us)))
        pos = np.vstack([quad_pos, payload_pos]) + self._pos_std * n[:9].reshape(3, 3)
        q = perturb_attitude(quad_q, self._att_std * n[9:15].reshape(2, 3))
        pos[~visible] = np.nan
        q[~visible[:2]] = np.nan
        return MocapFrame(int(time_us), pos, q, visible)

    def _visible(self, time_us: int) -> list[bool]:
        seen = not self.scheduled_dropout(time_us)
        return [seen, seen, seen and self.cfg.payload_marker]


class SensorSuite:
    """The IMUs and the motion capture of sim.config.SensorsConfig ``cfg``, with the capture
    latency: :meth:`measure` takes the plant's samples on the IMU grid and returns the IMU
    samples and the motion-capture frames delivered by then."""

    def __init__(self, cfg, gravity: float):
        self.cfg = cfg
        self.imu = Imu(cfg.imu, gravity, cfg.seed)
        self.mocap = Mocap(cfg.mocap, cfg.seed)
        self._captures_every = cfg.imu.rate_hz // cfg.mocap.rate_hz  # IMU samples per capture
        self._pending: deque[tuple[int, MocapFrame]] = deque()

    @property
    def imu_rate_hz(self) -> int:
        return int(self.cfg.imu.rate_hz)

    def reset(self) -> None:
        """As a fresh start: seeds and biases anew, frames under way dropped."""
        self.imu.reset()
        self.mocap.reset()
        self._pending.clear()

    def measure(self, samples, now_us: int) -> tuple[list[ImuSample], list[MocapFrame]]:
        """(IMU samples, motion-capture frames due) for the plant's samples ``samples``
        (sim.plant.StateSamples on the IMU grid: ``index`` j at j / imu rate_hz) up to sim time
        ``now_us``: every IMU sample, and the frames whose delivery (capture + latency) is
        <= ``now_us``, older captures included."""
        time_us = np.rint(np.asarray(samples.time_s) * 1e6).astype(np.int64)
        imu = self.imu.measure(time_us, samples.quad_q, samples.quad_rates, samples.quad_acc)
        rows = np.flatnonzero(np.asarray(samples.index) % self._captures_every == 0)
        if len(rows):
            frames = self.mocap.capture(
                time_us[rows], samples.quad_pos[rows], samples.quad_q[rows],
                samples.payload_pos[rows],
            )  # fmt: skip
            self._pending.extend((f.time_us + self.mocap.latency_us, f) for f in frames)
        return imu, self.due(now_us)

    def due(self, now_us: int) -> list[MocapFrame]:
        """The frames under way whose delivery time is <= ``now_us``, oldest first."""
        out = []
        while self._pending and self._pending[0][0] <= now_us:
            out.append(self._pending.popleft()[1])
        return out

    def parked(self, state) -> MocapFrame:
        """A fresh frame of the plant state ``state`` (sim.plant.PlantState) while it is
        parked (WAITING)."""
        return self.mocap.parked(
            round(state.time_s * 1e6), state.quad_pos, state.quad_q, state.payload_pos
        )
