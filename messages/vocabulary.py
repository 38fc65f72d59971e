"""The dialect's tandem enums as Python enums: one vocabulary for every process.

Each member's value is the generated dialect's constant (``messages/tandem.xml``), and
``tests/test_messages_dialect.py`` checks that every class holds exactly its enum's entries, so
a value written out by hand anywhere else is a defect. ``str(member)`` is the short name the
CLI, the recorder and the logs print (``Mode.HOLD`` -> ``"HOLD"``).
"""

from __future__ import annotations

from enum import IntEnum, IntFlag

from messages.dialect import mavlink


class _Named(IntEnum):
    def __str__(self) -> str:
        return self.name


class Mode(_Named):
    """TANDEM_MODE: the fc's flight mode (HEARTBEAT custom_mode, TANDEM_CONTROLLER_STATUS.mode)."""

    STANDBY = mavlink.TANDEM_MODE_STANDBY
    HOLD = mavlink.TANDEM_MODE_HOLD
    MISSION = mavlink.TANDEM_MODE_MISSION
    GOTO = mavlink.TANDEM_MODE_GOTO


class SimStatus(_Named):
    """TANDEM_SIM_STATUS: the simulator's state (TANDEM_SIM_STATE.sim_status)."""

    WAITING = mavlink.TANDEM_SIM_STATUS_WAITING
    RUNNING = mavlink.TANDEM_SIM_STATUS_RUNNING
    PAUSED = mavlink.TANDEM_SIM_STATUS_PAUSED
    DIVERGED = mavlink.TANDEM_SIM_STATUS_DIVERGED


class QpStatus(_Named):
    """TANDEM_QP_STATUS: how a tick's command was found (TANDEM_CONTROLLER_STATUS.qp_status)."""

    SOLVED = mavlink.TANDEM_QP_STATUS_SOLVED
    FALLBACK_SHIFTED = mavlink.TANDEM_QP_STATUS_FALLBACK_SHIFTED
    FALLBACK_TRIM = mavlink.TANDEM_QP_STATUS_FALLBACK_TRIM
    NOT_RUN = mavlink.TANDEM_QP_STATUS_NOT_RUN
    INFEASIBLE = mavlink.TANDEM_QP_STATUS_INFEASIBLE
    MAX_ITER = mavlink.TANDEM_QP_STATUS_MAX_ITER
    SOLVED_BY_PIQP = mavlink.TANDEM_QP_STATUS_SOLVED_BY_PIQP


class Failsafe(IntFlag):
    """TANDEM_FAILSAFE bits: the fc's active failsafes (TANDEM_CONTROLLER_STATUS.failsafes)."""

    STATE_LOST = mavlink.TANDEM_FAILSAFE_STATE_LOST
    GCS_LOST = mavlink.TANDEM_FAILSAFE_GCS_LOST
    ESTIMATOR = mavlink.TANDEM_FAILSAFE_ESTIMATOR
    DEADLINE = mavlink.TANDEM_FAILSAFE_DEADLINE
    BOUNDS = mavlink.TANDEM_FAILSAFE_BOUNDS


class EstimatorFlags(IntFlag):
    """TANDEM_ESTIMATOR_FLAGS bits: what the fc's estimator fused (TANDEM_ESTIMATE.flags)."""

    MOCAP_QUAD1 = mavlink.TANDEM_ESTIMATOR_MOCAP_QUAD1
    MOCAP_QUAD2 = mavlink.TANDEM_ESTIMATOR_MOCAP_QUAD2
    MOCAP_PAYLOAD = mavlink.TANDEM_ESTIMATOR_MOCAP_PAYLOAD
    MOCAP_LOST = mavlink.TANDEM_ESTIMATOR_MOCAP_LOST
    REJECTED = mavlink.TANDEM_ESTIMATOR_REJECTED
    IMU_GAP = mavlink.TANDEM_ESTIMATOR_IMU_GAP
    RESET = mavlink.TANDEM_ESTIMATOR_RESET


DIALECT_ENUMS: dict[str, tuple[type[IntEnum] | type[IntFlag], str]] = {
    "TANDEM_MODE": (Mode, "TANDEM_MODE_"),
    "TANDEM_SIM_STATUS": (SimStatus, "TANDEM_SIM_STATUS_"),
    "TANDEM_QP_STATUS": (QpStatus, "TANDEM_QP_STATUS_"),
    "TANDEM_FAILSAFE": (Failsafe, "TANDEM_FAILSAFE_"),
    "TANDEM_ESTIMATOR_FLAGS": (EstimatorFlags, "TANDEM_ESTIMATOR_"),
}
"""Dialect enum name -> (its Python enum, the prefix its entries' names drop)."""


def name_of(enum: type[IntEnum], value: int) -> str:
    """The member's name for a wire value, or ``"?<value>"`` for one the dialect lacks."""
    try:
        return enum(value).name
    except ValueError:
        return f"?{value}"


def flag_names(flags: type[IntFlag], bits: int) -> list[str]:
    """The names of the members of ``flags`` set in ``bits``, lowest bit first."""
    return [m.name for m in sorted(flags, key=int) if m.name and bits & m]
