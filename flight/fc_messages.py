"""tandem-fc's outbound frames, built from values (no bus, no state): the rotor command
(HIL_ACTUATOR_CONTROLS), the controller status, the HEARTBEAT and the park request a
finished landing sends the simulator."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flight.model import X_PAYLOAD_POS
from flight.mpc import ControlResult
from messages import keys
from messages.dialect import CONTROLLER_IDS, PRED_POINTS
from messages.dialect import mavlink as mav

QP_STATUS_IDS = {
    "solved": mav.TANDEM_QP_STATUS_SOLVED,
    "fallback_shifted": mav.TANDEM_QP_STATUS_FALLBACK_SHIFTED,
    "fallback_trim": mav.TANDEM_QP_STATUS_FALLBACK_TRIM,
}


def qp_status_id(result: ControlResult | None) -> int:
    """TANDEM_QP_STATUS of a tick: NOT_RUN without a QP (disarmed, LQR), else the outcome."""
    if result is None or (result.qp_status == "not_run" and not result.fallback):
        return mav.TANDEM_QP_STATUS_NOT_RUN
    if result.status == "solved" and result.solver_fallback:
        return mav.TANDEM_QP_STATUS_SOLVED_BY_PIQP  # DAQP failed, piqp answered
    return QP_STATUS_IDS.get(result.status, mav.TANDEM_QP_STATUS_FALLBACK_TRIM)


def predicted_path(result: ControlResult | None) -> tuple[np.ndarray, int]:
    """The published prediction: payload positions (3, PRED_POINTS), zero-padded, and the
    horizon length N (points 0..N valid; 0 without a prediction)."""
    pred = np.zeros((3, PRED_POINTS))
    if result is None or result.predicted_states is None:
        return pred, 0
    path = np.asarray(result.predicted_states)[:, X_PAYLOAD_POS].T
    if path.shape[1] > PRED_POINTS:
        raise ValueError(f"prediction of {path.shape[1]} points exceeds the wire's {PRED_POINTS}")
    pred[:, : path.shape[1]] = path
    return pred, path.shape[1] - 1


def _base_mode(armed: bool) -> int:
    base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    return base | mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else base


def actuator_controls(
    time_usec: int, u, rotor_speed_max: float, armed: bool, lockstep: bool
) -> mav.MAVLink_hil_actuator_controls_message:
    """Rotor speeds ``u`` (8,) rad/s as controls[0..7] = u / ``rotor_speed_max``, for the
    state of ``time_usec`` (sim us), with the lockstep flag in lockstep."""
    controls = np.zeros(16)
    controls[:8] = np.asarray(u, dtype=float) / rotor_speed_max
    flags = mav.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP if lockstep else 0
    return mav.MAVLink_hil_actuator_controls_message(
        time_usec, controls.tolist(), _base_mode(armed), flags
    )


@dataclass(frozen=True)
class TickReport:
    """One control tick as TANDEM_CONTROLLER_STATUS reports it: the state it answered
    (``state_us``, sim us), the law's ``result`` (None: not run), the reference's payload
    position ``ref_pos_m`` (3,) at the state's time, ``deadline_slack_s`` and ``latency_s``
    (wall s: the command's deadline minus its publication; from the state's receipt)."""

    state_us: int
    tick: int
    controller: str
    mode: int
    result: ControlResult | None
    failsafe_bits: int
    deadline_slack_s: float
    missed_deadlines: int
    latency_s: float
    ref_pos_m: np.ndarray


def controller_status(r: TickReport) -> mav.MAVLink_tandem_controller_status_message:
    pred, horizon_len = predicted_path(r.result)
    result = r.result
    return mav.MAVLink_tandem_controller_status_message(
        time_usec=r.state_us,
        tick=r.tick,
        controller=CONTROLLER_IDS[r.controller],
        mode=r.mode,
        qp_status=qp_status_id(result),
        failsafe=r.failsafe_bits,
        solve_time=0.0 if result is None else result.solve_time_s,
        iterations=0 if result is None else min(int(result.iterations), 65535),
        cost=float("nan") if result is None else result.cost,
        max_slack=0.0 if result is None else result.max_slack,
        deadline_slack=r.deadline_slack_s,
        missed_deadlines=r.missed_deadlines,
        latency=r.latency_s,
        ref_pos=np.asarray(r.ref_pos_m, dtype=float).tolist(),
        horizon_len=horizon_len,
        pred_x=pred[0].tolist(),
        pred_y=pred[1].tolist(),
        pred_z=pred[2].tolist(),
    )


def heartbeat(mode: int, armed: bool, failsafe: bool) -> mav.MAVLink_heartbeat_message:
    """HEARTBEAT: MAV_TYPE_QUADROTOR, the armed flag, custom_mode = TANDEM_MODE ``mode``;
    MAV_STATE CRITICAL when armed with a ``failsafe`` active, ACTIVE armed, else STANDBY."""
    if armed:
        status = mav.MAV_STATE_CRITICAL if failsafe else mav.MAV_STATE_ACTIVE
    else:
        status = mav.MAV_STATE_STANDBY
    return mav.MAVLink_heartbeat_message(
        mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_GENERIC, _base_mode(armed), mode, status, 3
    )


def park_request() -> mav.MAVLink_command_long_message:
    """MAV_CMD_TANDEM_RESET to the simulator: a landing ended, park the vehicle."""
    return mav.MAVLink_command_long_message(
        *keys.SIMULATOR, mav.MAV_CMD_TANDEM_RESET, 0, 0, 0, 0, 0, 0, 0, 0
    )
