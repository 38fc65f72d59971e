"""tandem-fc's two links watched: the simulator's states and the ground's HEARTBEAT.
STATE_LOST after ``state_timeout_ticks`` of the state clock's gaps (flight.state_intake),
GCS_LOST after ``gcs_heartbeat_timeout_s`` once a ground was heard; what raising them says
and does (flight.failsafes). Pure: the shell passes the wall clock (monotonic s)."""

from __future__ import annotations

from common.timing import TimingConfig
from flight.commander import Commander
from flight.effects import Text
from flight.failsafes import link_alarms, link_checks
from flight.node_config import FlightNodeConfig
from flight.state_intake import state_clock
from flight.vehicle_view import VehicleView
from messages.dialect import mavlink as mav


def watch_links(
    view: VehicleView,
    now_s: float,
    commander: Commander,
    timing: TimingConfig,
    cfg: FlightNodeConfig,
    announced_s: float,
) -> list[Text]:
    """Check both links at ``now_s`` (``announced_s``: the last HEARTBEAT change, which the
    lockstep simulator answers at once); ``view``'s failsafes updated, the texts to say."""
    mission = int(commander.mode) == mav.TANDEM_MODE_MISSION
    since_s, gap_s = state_clock(view.last_state, timing, mission, announced_s)
    view.failsafes, raised = link_checks(
        view.failsafes,
        now_s,
        commander.armed,
        since_s,
        view.gcs_rx_s,
        cfg.state_timeout_ticks * gap_s,
        cfg.gcs_heartbeat_timeout_s,
    )
    quiet_s = 0.0 if view.last_state is None else now_s - view.last_state.t_rx_s
    hold = cfg.gcs_loss_action == "hold"
    payload, t_s = view.where()
    return link_alarms(raised, quiet_s, hold, commander, payload, t_s)
