"""The default Rerun layout sent with every recording: the 3D scene beside tabs of plots.

Entity paths are those of :mod:`recorder.node` (``world/...``, ``plots/...``, ``log``).
"""

from __future__ import annotations

import rerun.blueprint as rrb


def _plots(name: str, *origins: str) -> rrb.Grid:
    return rrb.Grid(
        *(rrb.TimeSeriesView(origin=o, name=o.removeprefix("plots/")) for o in origins), name=name
    )


def default_blueprint() -> rrb.Blueprint:
    """3D view + text log on the left, plot tabs on the right; timeline ``sim_time``."""
    scene = rrb.Vertical(
        rrb.Spatial3DView(origin="world", name="scene"),
        rrb.TextLogView(origin="log", name="log"),
        row_shares=[3, 1],
    )
    tabs = rrb.Tabs(
        _plots("payload", "plots/payload/x", "plots/payload/y", "plots/payload/z"),
        _plots("rotors", "plots/rotors"),
        _plots("cables", "plots/alpha", "plots/beta", "plots/tension"),
        _plots("attitude", "plots/euler/quad1", "plots/euler/quad2"),
        _plots(
            "estimator",
            "plots/estimator/payload_std_mm",
            "plots/estimator/cable_std_deg",
            "plots/estimator/innovation_ratio",
            "plots/estimator/flags",
            "plots/estimator/gyro_bias_deg_s",
            "plots/estimator/accel_bias_m_s2",
        ),
        _plots(
            "solver",
            "plots/solver/solve_time_ms",
            "plots/solver/iterations",
            "plots/solver/qp_status",
            "plots/solver/max_slack",
            "plots/solver/missed_deadlines",
            "plots/solver/latency_ms",
        ),
    )
    return rrb.Blueprint(
        rrb.Horizontal(scene, tabs, column_shares=[1, 1]),
        rrb.TimePanel(timeline="sim_time"),
        collapse_panels=False,
    )
