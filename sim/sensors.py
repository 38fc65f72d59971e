"""The simulator's sensor models: each quad's IMU and motion capture (pure: no I/O, no clock).

Fed with the plant's state at the IMU's sample instants (:meth:`sim.plant.Plant.
advance_recorded`: the absolute grid j / rate_hz of sim time, so how the physics is split does
not matter), they return the frames of :mod:`messages.sensors`. Configured by sim.toml
[sensors] (:class:`sim.config.SensorsConfig`); seeded: every stream is a numpy Generator of
(seed, stream), restarted by :meth:`SensorSuite.reset`, and each sample or frame draws a fixed
count of numbers, so a run gives the same frames for the same seed whatever its batches. The
arithmetic runs in two numba kernels (:meth:`SensorSuite.compile_kernels` compiles them).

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

import math
from collections import deque

import numpy as np
from numba import njit

from messages.sensors import ImuSample, MocapFrame

STREAM_IMU = 0  # both quads' IMUs: each sample draws quad 1's 12 numbers, then quad 2's
STREAM_MOCAP = 2
STREAM_PARKED = 3  # frames of the parked pose (WAITING): their own stream, any number of them
STREAM_MOCAP_EVENTS = 4  # the uniforms deciding the motion capture's dropouts and outliers


def _rng(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), stream])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (3,) (np.cross costs ~10x this on small arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def rotate_to_body(q_wxyz, v_world) -> np.ndarray:
    """R^T v: world vectors (..., 3) in the body frame of attitudes q (..., 4) (wxyz,
    body -> world; normalised here)."""
    q = np.asarray(q_wxyz, dtype=float)
    q = q / np.sqrt(np.sum(q * q, axis=-1, keepdims=True))
    w, u = q[..., :1], q[..., 1:]
    v = np.asarray(v_world, dtype=float)
    uv = _cross(u, v)
    return v - 2.0 * w * uv + 2.0 * _cross(u, uv)


def perturb_attitude(q_wxyz, rotation) -> np.ndarray:
    """q (x) exp(rotation / 2): attitudes (..., 4) wxyz turned by body-frame rotation vectors
    (..., 3) rad; unit quaternions out."""
    q = np.asarray(q_wxyz, dtype=float)
    r = np.asarray(rotation, dtype=float)
    angle = np.sqrt(np.sum(r * r, axis=-1, keepdims=True))
    half = 0.5 * angle
    scale = np.where(angle > 0.0, np.sin(half) / np.where(angle > 0.0, angle, 1.0), 0.5)
    dw, dv = np.cos(half), scale * r
    w, v = q[..., :1], q[..., 1:]
    out = np.concatenate([w * dw - np.sum(v * dv, axis=-1, keepdims=True),
                          w * dv + dw * v + _cross(v, dv)], axis=-1)  # fmt: skip
    return out / np.sqrt(np.sum(out * out, axis=-1, keepdims=True))


@njit(cache=True)
def _imu_kernel(q, rates, acc, g, z, std, gyro_bias, accel_bias, gyro_out, accel_out):
    """Both quads' IMU readings at K instants into ``gyro_out``, ``accel_out`` (K, 2, 3),
    biases (2, 3) walked in place: per sample and quad the 12 normals ``z[j, k]`` scaled by
    ``std`` (12,) are gyro walk, gyro white, accel walk, accel white (3 axes each). Specific
    force R^T (a + g e_z) from ``q`` (K, 2, 4) wxyz and ``acc`` (K, 2, 3) world."""
    for j in range(q.shape[0]):
        for k in range(2):
            qw, qx, qy, qz = q[j, k, 0], q[j, k, 1], q[j, k, 2], q[j, k, 3]
            nq = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            qw, qx, qy, qz = qw / nq, qx / nq, qy / nq, qz / nq
            vx, vy, vz = acc[j, k, 0], acc[j, k, 1], acc[j, k, 2] + g
            # R^T v = v - 2 w (u x v) + 2 u x (u x v), u = (qx, qy, qz)
            cx, cy, cz = qy * vz - qz * vy, qz * vx - qx * vz, qx * vy - qy * vx
            ddx, ddy, ddz = qy * cz - qz * cy, qz * cx - qx * cz, qx * cy - qy * cx
            body = (vx - 2.0 * qw * cx + 2.0 * ddx, vy - 2.0 * qw * cy + 2.0 * ddy,
                    vz - 2.0 * qw * cz + 2.0 * ddz)  # fmt: skip
            for i in range(3):
                gyro_bias[k, i] += std[i] * z[j, k, i]
                accel_bias[k, i] += std[6 + i] * z[j, k, 6 + i]
                gyro_out[j, k, i] = rates[j, k, i] + gyro_bias[k, i] + std[3 + i] * z[j, k, 3 + i]
                accel_out[j, k, i] = body[i] + accel_bias[k, i] + std[9 + i] * z[j, k, 9 + i]


@njit(cache=True)
def _mocap_kernel(
    times, quad_pos, quad_q, payload_pos, n, u, visible, until, p_drop, length_us, p_out,
    size, pos_std, att_std, pos_out, q_out,
):  # fmt: skip
    """K motion-capture frames into ``pos_out`` (K, 3, 3), ``q_out`` (K, 2, 4) and
    ``visible`` (K, 3) (in: the scheduled dropouts and the marker; out: also the random
    dropouts, ``until`` (3,) us the end of each body's, in place). Per frame the normals
    ``n`` (K, 24): position 9, attitude 6, outlier direction 9; the uniforms ``u`` (K, 6):
    dropout start 3, outlier 3. Lost bodies are NaN."""
    for j in range(times.shape[0]):
        t = times[j]
        for b in range(3):
            if visible[j, b] and p_drop > 0.0:
                if t < until[b]:
                    visible[j, b] = False
                elif u[j, b] < p_drop:
                    until[b] = t + length_us
                    visible[j, b] = False
            for i in range(3):
                src = quad_pos[j, b, i] if b < 2 else payload_pos[j, i]
                pos_out[j, b, i] = src + pos_std * n[j, 3 * b + i]
            if visible[j, b] and p_out > 0.0 and u[j, 3 + b] < p_out:
                d0, d1, d2 = n[j, 15 + 3 * b], n[j, 16 + 3 * b], n[j, 17 + 3 * b]
                nd = max(math.sqrt(d0 * d0 + d1 * d1 + d2 * d2), 1e-12)
                pos_out[j, b, 0] += size * d0 / nd
                pos_out[j, b, 1] += size * d1 / nd
                pos_out[j, b, 2] += size * d2 / nd
            if not visible[j, b]:
                for i in range(3):
                    pos_out[j, b, i] = np.nan
        for k in range(2):
            rx = att_std * n[j, 9 + 3 * k]
            ry = att_std * n[j, 10 + 3 * k]
            rz = att_std * n[j, 11 + 3 * k]
            angle = math.sqrt(rx * rx + ry * ry + rz * rz)
            scale = math.sin(0.5 * angle) / angle if angle > 0.0 else 0.5
            dw, dx, dy, dz = math.cos(0.5 * angle), scale * rx, scale * ry, scale * rz
            w, x, y, z = quad_q[j, k, 0], quad_q[j, k, 1], quad_q[j, k, 2], quad_q[j, k, 3]
            ow = w * dw - x * dx - y * dy - z * dz  # q (x) dq
            ox = w * dx + x * dw + y * dz - z * dy
            oy = w * dy - x * dz + y * dw + z * dx
            oz = w * dz + x * dy - y * dx + z * dw
            no = math.sqrt(ow * ow + ox * ox + oy * oy + oz * oz)
            if not visible[j, k]:
                no = np.nan
            q_out[j, k, 0], q_out[j, k, 1] = ow / no, ox / no
            q_out[j, k, 2], q_out[j, k, 3] = oy / no, oz / no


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
        """A fresh start: the stream restarted, turn-on biases drawn anew (quad 1's gyro and
        accelerometer, then quad 2's)."""
        c = self.cfg
        self._rng = _rng(self.seed, STREAM_IMU)
        z = self._rng.standard_normal((2, 6))
        self.gyro_bias = np.ascontiguousarray(c.gyro_turn_on_bias * z[:, :3])  # (2, 3) rad/s
        self.accel_bias = np.ascontiguousarray(c.accel_turn_on_bias * z[:, 3:])  # (2, 3) m/s^2

    def measure(self, time_us, quad_q, quad_rates, quad_acc) -> list[ImuSample]:
        """Samples of both quads at K instants, in time order (quad 1 then quad 2 at each):
        ``time_us`` (K,) int, ``quad_q`` (K, 2, 4) wxyz body -> world, ``quad_rates`` (K, 2, 3)
        rad/s body FLU, ``quad_acc`` (K, 2, 3) m/s^2 world (true accelerations)."""
        times = np.asarray(time_us).astype(np.int64).reshape(-1).tolist()
        n = len(times)
        if n == 0:
            return []
        z = self._rng.standard_normal((n, 2, 12))
        gyro, accel = np.empty((n, 2, 3)), np.empty((n, 2, 3))
        _imu_kernel(
            np.ascontiguousarray(quad_q, dtype=float), np.ascontiguousarray(quad_rates, dtype=float),
            np.ascontiguousarray(quad_acc, dtype=float), self.gravity, z, self._std,
            self.gyro_bias, self.accel_bias, gyro, accel,
        )  # fmt: skip
        return [
            ImuSample(t, k, accel[j, k], gyro[j, k]) for j, t in enumerate(times) for k in (0, 1)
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
        pos, q = np.empty((k, 3, 3)), np.empty((k, 2, 4))
        _mocap_kernel(
            times, np.ascontiguousarray(quad_pos, dtype=float),
            np.ascontiguousarray(quad_q, dtype=float), np.ascontiguousarray(payload_pos, dtype=float),
            n, u, visible, self._dropout_until_us, c.dropout_probability, self._length_us,
            c.outlier_probability, c.outlier_size_m, self._pos_std, self._att_std, pos, q,
        )  # fmt: skip
        return [MocapFrame(int(t), pos[j], q[j], visible[j]) for j, t in enumerate(times.tolist())]

    def parked(self, time_us: int, quad_pos, quad_q, payload_pos) -> MocapFrame:
        """A frame of the parked pose (WAITING: sim time stands still) from its own stream,
        the same frame however often it is asked for (the stream starts afresh each time):
        noise and the scheduled dropouts, no random dropout or outlier. How many frames a
        controller hears before arming depends on the wall clock; identical frames keep the
        flight after it bit-identical run to run."""
        n = _rng(self.seed, STREAM_PARKED).standard_normal(15)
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

    @staticmethod
    def compile_kernels() -> None:
        """Compile the models' numba kernels now, on scratch (no stream is touched): a fresh
        environment compiles for seconds, better before the first state than in a step."""
        q = np.zeros((1, 2, 4))
        q[..., 0] = 1.0
        _imu_kernel(q, np.zeros((1, 2, 3)), np.zeros((1, 2, 3)), 9.81, np.zeros((1, 2, 12)),
                    np.zeros(12), np.zeros((2, 3)), np.zeros((2, 3)), np.empty((1, 2, 3)),
                    np.empty((1, 2, 3)))  # fmt: skip
        _mocap_kernel(np.zeros(1, dtype=np.int64), np.zeros((1, 2, 3)), q, np.zeros((1, 3)),
                      np.zeros((1, 24)), np.zeros((1, 6)), np.ones((1, 3), dtype=np.bool_),
                      np.zeros(3, dtype=np.int64), 0.0, 1, 0.0, 0.0, 0.0, 0.0,
                      np.empty((1, 3, 3)), np.empty((1, 2, 4)))  # fmt: skip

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
