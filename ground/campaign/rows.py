"""Which columns of a campaign row are measurements of this run (wall times, solve times,
where and when it flew, which stack) and which a lockstep flight determines: two flights of
the same case, warm or fresh, on any machine, must agree on every determined column."""

from __future__ import annotations

# Wall-clock measurements and run facts: they differ between two flights of the same case.
MEASURED = frozenset(
    {
        "case_wall_s",
        "wall_s",
        "started_utc",
        "host",
        "recording",
        "stack",
        "stack_note",
        "stack_up_s",
        "stack_stop_s",
        "reset_s",
        "node_exit_codes",
        "missed_deadlines",
    }
)
MEASURED_PREFIXES = ("solve_ms_", "latency_ms_")


def measured_column(name: str) -> bool:
    """True for a column that measures this run (wall or CPU time, host, stack), not the
    flight."""
    return name in MEASURED or name.startswith(MEASURED_PREFIXES)


def determined(row: dict) -> dict:
    """The row without its measured columns."""
    return {k: v for k, v in row.items() if not measured_column(k)}
