"""The generated tandem dialect module (MAVLink 2, Python 3), re-exported in one place.

``mavlink`` is ``messages/generated/tandem.py`` (regenerate with ``python -m messages.generate``):
its message classes, enums (e.g. ``mavlink.TANDEM_MODE_HOLD``) and the ``MAVLink`` codec class.
"""

from __future__ import annotations

from messages.generated import tandem as mavlink

TANDEM_MESSAGE_IDS = (
    mavlink.MAVLINK_MSG_ID_TANDEM_SIM_STATE,
    mavlink.MAVLINK_MSG_ID_TANDEM_CONTROLLER_STATUS,
    mavlink.MAVLINK_MSG_ID_TANDEM_TRUTH_SAMPLES,  # robust-flight block 52520-52529
    mavlink.MAVLINK_MSG_ID_TANDEM_PLANT,  # robust-flight block 52520-52529
    mavlink.MAVLINK_MSG_ID_TANDEM_MOCAP,  # sensors and estimation, same block
    mavlink.MAVLINK_MSG_ID_TANDEM_SENSOR_TICK,
    mavlink.MAVLINK_MSG_ID_TANDEM_ESTIMATE,
    mavlink.MAVLINK_MSG_ID_TANDEM_IMU_BIAS,
    mavlink.MAVLINK_MSG_ID_TANDEM_BUS_DROPS,  # operations block 52550-52559
)
"""Ids of the custom messages (block 52500-52519, plus the issue blocks 52520-52559)."""

TANDEM_COMMAND_IDS = (
    mavlink.MAV_CMD_TANDEM_TIMED_WAYPOINT,
    mavlink.MAV_CMD_TANDEM_SET_CONTROLLER,
    mavlink.MAV_CMD_TANDEM_RESET,  # operations block 52550-52559
    mavlink.MAV_CMD_TANDEM_SET_PACE,
    mavlink.MAV_CMD_TANDEM_LOAD_CASE,
)
"""Custom MAV_CMD values (block 52500-52519)."""

MESSAGE_NAMES = frozenset(cls.msgname for cls in mavlink.mavlink_map.values())
"""Every message name the dialect knows (common.xml's and ours)."""

CONTROLLER_IDS = {"mpc": mavlink.TANDEM_CONTROLLER_MPC, "lqr": mavlink.TANDEM_CONTROLLER_LQR}
"""Control-law names (CLI, config) -> TANDEM_CONTROLLER values (wire): the one lookup."""

CONTROLLER_NAMES = {v: k for k, v in CONTROLLER_IDS.items()}
"""TANDEM_CONTROLLER values (wire) -> control-law names."""

PRED_POINTS = 16
"""Capacity of TANDEM_CONTROLLER_STATUS.pred_x/y/z: horizon N <= PRED_POINTS - 1."""
