"""tandem-fc's sensor side: HIGHRES_IMU and TANDEM_MOCAP into the EKF, a TANDEM_SENSOR_TICK
into the vehicle state the controllers fly on, and the estimate's own messages.

Pure apart from building MAVLink messages: no bus, no clock. World frame z up, SI.
"""

from __future__ import annotations

import math
from collections import deque
from typing import TYPE_CHECKING

import numpy as np

from flight.estimator import rigid_body_state
from flight.state_intake import ReceivedState
from messages import sensors as wire
from messages.dialect import mavlink as mav
from messages.state import SimStateArrays

if TYPE_CHECKING:  # (the EKF and its numba kernels: imported by a fc that flies on sensors)
    from flight.ekf import CableEkf, Estimate

# s of wall time a tick waits for its frames before it goes on without them: in real time one
# actuator period's worth (a late inner-loop command is worse than a step on the model); in
# lockstep frames are never lost on a live bus, only late on a loaded machine, and going on
# without one would make the flight depend on the wall clock
TICK_WAIT_S = {"realtime": 0.02, "lockstep": 1.0}
STATUS_EVERY = 10  # one ESTIMATOR_STATUS (and TANDEM_IMU_BIAS) per this many TANDEM_ESTIMATE
_GOOD = (
    mav.ESTIMATOR_ATTITUDE
    | mav.ESTIMATOR_VELOCITY_HORIZ
    | mav.ESTIMATOR_VELOCITY_VERT
    | mav.ESTIMATOR_POS_HORIZ_REL
    | mav.ESTIMATOR_POS_HORIZ_ABS
    | mav.ESTIMATOR_POS_VERT_ABS
)


def imu_bias(est: Estimate):
    """TANDEM_IMU_BIAS of an estimate: both quads' accelerometer (m/s^2) and gyro (rad/s)
    biases with their std, body FLU (TANDEM_ESTIMATE has room for the gyro's only)."""
    return mav.MAVLink_tandem_imu_bias_message(
        time_usec=est.time_us,
        accel_bias=est.accel_bias.tolist(),
        accel_bias_std=est.accel_bias_std.tolist(),
        gyro_bias=est.gyro_bias.tolist(),
        gyro_bias_std=est.gyro_bias_std.tolist(),
    )


def estimator_status(est: Estimate, flags: int, ratio: float):
    """ESTIMATOR_STATUS of an estimate: every solution flag while the motion capture is fused
    (only attitude and velocities on the IMU and model alone), the mocap innovation ratio as
    the position ratios, the payload's position std as the accuracies (m)."""
    lost = bool(flags & mav.TANDEM_ESTIMATOR_MOCAP_LOST)
    good = (mav.ESTIMATOR_ATTITUDE | mav.ESTIMATOR_VELOCITY_HORIZ) if lost else _GOOD
    return mav.MAVLink_estimator_status_message(
        time_usec=est.time_us,
        flags=good,
        vel_ratio=0.0,
        pos_horiz_ratio=ratio,
        pos_vert_ratio=ratio,
        mag_ratio=0.0,
        hagl_ratio=0.0,
        tas_ratio=0.0,
        pos_horiz_accuracy=float(math.hypot(est.std[0], est.std[2])),
        pos_vert_accuracy=float(est.std[4]),
    )


class SensorFeed:
    """The EKF fed from the bus. ``on_sensor(msg)`` for IMU and mocap frames, ``on_tick(msg,
    t_rx)`` for a tick, then ``ready(now)`` -> the (vehicle state as SimStateArrays, x (26,),
    t_rx) of each tick whose samples are in, x NaN before the first mocap frame; ``command(time_us, u)`` for every rotor command sent;
    ``estimate_messages()`` -> TANDEM_ESTIMATE (and ESTIMATOR_STATUS) when one is due
    (``estimate_period_us``)."""

    def __init__(
        self, ekf: CableEkf, estimate_period_us: int, cable_length_m: float, tick_wait_s: float
    ):
        self.ekf = ekf
        self.tick_wait_s = tick_wait_s
        self.estimate_period_us = int(estimate_period_us)
        self.length_m = cable_length_m
        self.off_grid = 0  # IMU samples not on the estimator's IMU grid (count, dropped)
        self._last_estimate: Estimate | None = None
        self._published_us: int | None = None
        self._mocap_lost = False
        self._estimates = 0
        self._pending: deque[tuple[wire.SensorTick, float, int]] = deque()
        self._mocap_expected = self._mocap_received = 0  # frames announced by ticks / in
        self.lost_waits = 0  # ticks that went on without all their frames (count)

    def reset(self) -> None:
        """A parked or restarted simulator: start again from its next mocap frame."""
        self.ekf.reset()
        self._pending.clear()
        self._mocap_expected = self._mocap_received = 0
        self._last_estimate = None
        self._published_us = None
        self._mocap_lost = False

    def on_sensor(self, msg) -> None:
        if msg.get_type() == "HIGHRES_IMU":
            imu = wire.decode_imu(msg)
            if imu.time_us % self.ekf.imu_period_us:
                self.off_grid += 1
                return
            self.ekf.add_imu(imu.time_us, imu.quad, imu.gyro_flu, imu.accel_flu)
        else:
            frame = wire.decode_mocap(msg)
            self._mocap_received += 1
            self.ekf.add_mocap(frame.time_us, frame.pos, frame.q, frame.visible)

    def command(self, time_us: int, u) -> None:
        self.ekf.add_command(time_us, u)

    def on_tick(self, msg, t_rx: float) -> None:
        """A TANDEM_SENSOR_TICK received at monotonic ``t_rx``: answered by :meth:`ready` once
        its frames are in (Zenoh orders frames per key only: a tick can overtake them)."""
        tick = wire.decode_sensor_tick(msg)
        self._mocap_expected += tick.mocap_count
        self._pending.append((tick, t_rx, self._mocap_expected))

    def ready(self, now: float) -> list[ReceivedState]:
        """The vehicle state (the estimate as x) of each pending tick, oldest first, received
        at its tick's t_rx, once its frames
        are in: both quads' IMU samples at the tick's own time, and as many mocap frames as
        the ticks so far announced (each key keeps its order, so counting is enough); or
        once it waited ``tick_wait_s`` (a lost frame: counted in ``lost_waits``; the
        prediction runs on the model there, flagged). Waiting for every frame is what keeps
        a lockstep flight bit-identical run to run: the estimate at a tick never depends on
        which frame happened to arrive first."""
        out = []
        while self._pending:
            tick, t_rx, mocap_expected = self._pending[0]
            imu_in = not tick.imu_count or self.ekf.has_imu(tick.time_us)
            if not (imu_in and self._mocap_received >= mocap_expected):
                if now - t_rx < self.tick_wait_s:
                    break
                self.lost_waits += 1
                self._mocap_received = max(self._mocap_received, mocap_expected)  # resync
            self._pending.popleft()
            out.append(ReceivedState(*self._state_at(tick), t_rx))
        return out

    def _state_at(self, tick) -> tuple[SimStateArrays, np.ndarray]:
        if tick.time_us < (self._last_estimate.time_us if self._last_estimate else -1):
            self.reset()  # the simulator's clock went back: parked or restarted
        if tick.sim_status == mav.TANDEM_SIM_STATUS_WAITING:
            self.ekf.restart_from_latest()  # parked: from the newest (identical) frame alone
        est = self.ekf.advance_to(tick.time_us)
        self._last_estimate = est
        x = np.full(26, np.nan) if est is None else est.x
        quad_pos, quad_vel, quats, rates, payload, payload_vel = rigid_body_state(x, self.length_m)
        state = SimStateArrays(
            time_usec=tick.time_us,
            tick=tick.tick,
            quad_pos=quad_pos,
            quad_vel=quad_vel,
            quad_q=quats,
            quad_rates=rates,
            payload_pos=payload,
            payload_vel=payload_vel,
            cable_tension=np.full(2, np.nan),  # not estimated
            cable_taut=np.ones(2, bool),
            rotor_speed=np.full(8, np.nan),
            sim_status=tick.sim_status,
        )
        return state, x

    def mocap_change(self) -> str | None:
        """A text when the motion capture was lost or came back since the last call."""
        est = self._last_estimate
        if est is None:
            return None
        lost = bool(est.flags & mav.TANDEM_ESTIMATOR_MOCAP_LOST)
        if lost == self._mocap_lost:
            return None
        self._mocap_lost = lost
        if lost:
            return (
                f"fc: estimator: no motion capture for {self.ekf.s.mocap_timeout_s:.2f} s: "
                "flying on IMU and model"
            )
        return "fc: estimator: motion capture back"

    def estimate_messages(self) -> list:
        """TANDEM_ESTIMATE of the last tick's estimate if one is due, with ESTIMATOR_STATUS
        (MAVLink's summary, as PX4's EKF2 sends it) and TANDEM_IMU_BIAS every
        ``STATUS_EVERY``-th; else []."""
        est = self._last_estimate
        if est is None:
            return []
        if self._published_us is not None and (
            est.time_us - self._published_us < self.estimate_period_us
        ):
            return []
        self._published_us = est.time_us
        flags, ratio = (
            est.flags,
            est.innovation_ratio if math.isfinite(est.innovation_ratio) else 0.0,
        )
        self.ekf.take_flags()
        out = [
            mav.MAVLink_tandem_estimate_message(
                time_usec=est.time_us,
                x=est.x.tolist(),
                std=est.std.tolist(),
                gyro_bias=est.gyro_bias.tolist(),
                flags=flags & 0xFFFF,
                innovation_ratio=ratio,
            )
        ]
        self._estimates += 1
        if self._estimates % STATUS_EVERY == 1:
            out += [estimator_status(est, flags, ratio), imu_bias(est)]
        return out
