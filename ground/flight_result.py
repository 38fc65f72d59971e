"""The summary of one flight as a value: :class:`FlightSummary`, its parts and :class:`Result`.

:func:`ground.summary.flight_summary` builds it (live in ``fly``, from a recording in
``report``); ``fly --json``, ``report --json`` and ``compare``'s ``summaries.json`` write
:meth:`FlightSummary.to_json`, a campaign's results row holds :meth:`FlightSummary.to_row`,
and :meth:`FlightSummary.from_json` reads either JSON back (also files written before a key
was added: a missing key is None, or the part's default). :data:`LAYOUT` is the one list of
keys, in the order the JSON has always had. Units are in the names; world frame z up.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any


class Result(StrEnum):
    """How a flight ended (the summary's and a campaign row's ``result``)."""

    COMPLETED = "completed"  # the whole mission, within config/limits.toml
    DEGRADED = "degraded"  # the whole mission, outside a limit (``limit``, ``broke``)
    INTERRUPTED = "interrupted"  # the mission did not run to its end (``reason``)
    DIVERGED = "diverged"  # the simulator diverged (``diverged_at_s``, ``reason``)
    ERROR = "error"  # a campaign row only: the case could not fly (``reason``)


@dataclass(frozen=True)
class Violation:
    """The largest excursions beyond bounds.toml (``max_violation``): payload x below its
    bound, m; cable angles outside the alpha and |beta| bands, deg."""

    x_m: float | None = None
    alpha_deg: float | None = None
    beta_deg: float | None = None


@dataclass(frozen=True)
class Tracking:
    """Payload tracking against the reference (x clipped to its bound where ``clipped``), m,
    on the simulator's truth samples or the controller ticks (``metrics_source``)."""

    rmse_m: float | None = None
    rmse_clipped_m: float | None = None
    rmse_clipped_last10_m: float | None = None
    mean_offset_last10_m: float | None = None
    max_violation: Violation = field(default_factory=Violation)
    metrics_source: str = "ticks"  # "truth" or "ticks"
    truth_samples: int = 0
    truth_rate_hz: float | None = None
    rmse_clipped_last10_ticks_m: float | None = None  # the tick-sampled one, always


@dataclass(frozen=True)
class Rotors:
    """Rotor speeds over the flight's ticks, rad/s; the largest change between two ticks."""

    min_rad_s: float | None = None
    max_rad_s: float | None = None
    step_max_rad_s: float = 0.0


@dataclass(frozen=True)
class Solver:
    """MPC solve times over the ticks that solved, ms; ticks that flew a fallback."""

    p50_ms: float | None = None
    p99_ms: float | None = None
    max_ms: float | None = None
    fallback_ticks: int = 0


@dataclass(frozen=True)
class Timing:
    """Wall-clock figures: state receipt to command publish, ms; deadlines the fc missed in
    the flight; the flight's wall time from its start command, s."""

    latency_p50_ms: float | None = None
    latency_p99_ms: float | None = None
    missed_deadlines: int = 0
    wall_s: float | None = None


@dataclass(frozen=True)
class Safety:
    """The safety set over every simulator state of the flight (:mod:`ground.safety`)."""

    min_quad_separation_m: float | None = None
    min_cable_clearance_m: float | None = None
    min_cable_tension_n: float | None = None
    max_tilt_deg: float | None = None
    min_payload_below_m: float | None = None


# (JSON key path, attribute path of FlightSummary), in the JSON's order. The campaign row's
# column is the key path joined with "_".
LAYOUT: tuple[tuple[tuple[str, ...], str], ...] = (
    (("controller",), "controller"),
    (("trajectory",), "trajectory"),
    (("result",), "result"),
    (("diverged_at_s",), "diverged_at_s"),
    (("reason",), "reason"),
    (("limit",), "limit"),
    (("broke",), "broke"),
    (("rmse_m",), "tracking.rmse_m"),
    (("rmse_clipped_m",), "tracking.rmse_clipped_m"),
    (("rmse_clipped_last10_m",), "tracking.rmse_clipped_last10_m"),
    (("mean_offset_last10_m",), "tracking.mean_offset_last10_m"),
    (("max_violation", "x_m"), "tracking.max_violation.x_m"),
    (("max_violation", "alpha_deg"), "tracking.max_violation.alpha_deg"),
    (("max_violation", "beta_deg"), "tracking.max_violation.beta_deg"),
    (("metrics_source",), "tracking.metrics_source"),
    (("truth_samples",), "tracking.truth_samples"),
    (("truth_rate_hz",), "tracking.truth_rate_hz"),
    (("rmse_clipped_last10_ticks_m",), "tracking.rmse_clipped_last10_ticks_m"),
    (("rotor_min_rad_s",), "rotors.min_rad_s"),
    (("rotor_max_rad_s",), "rotors.max_rad_s"),
    (("rotor_step_max_rad_s",), "rotors.step_max_rad_s"),
    (("solve_ms", "p50"), "solver.p50_ms"),
    (("solve_ms", "p99"), "solver.p99_ms"),
    (("solve_ms", "max"), "solver.max_ms"),
    (("latency_ms", "p50"), "timing.latency_p50_ms"),
    (("latency_ms", "p99"), "timing.latency_p99_ms"),
    (("missed_deadlines",), "timing.missed_deadlines"),
    (("ticks",), "ticks"),
    (("sim_s",), "sim_s"),
    (("safety", "min_quad_separation_m"), "safety.min_quad_separation_m"),
    (("safety", "min_cable_clearance_m"), "safety.min_cable_clearance_m"),
    (("safety", "min_cable_tension_n"), "safety.min_cable_tension_n"),
    (("safety", "max_tilt_deg"), "safety.max_tilt_deg"),
    (("safety", "min_payload_below_m"), "safety.min_payload_below_m"),
    (("fallback_ticks",), "solver.fallback_ticks"),
    (("wall_s",), "timing.wall_s"),
    (("recording",), "recording"),
)
PARTS = {
    "tracking": Tracking,
    "tracking.max_violation": Violation,
    "rotors": Rotors,
    "solver": Solver,
    "timing": Timing,
    "safety": Safety,
}
REQUIRED = ("controller", "trajectory", "result")  # every summary names these


@dataclass(frozen=True)
class FlightSummary:
    """One flight: who flew what, how it ended and why, and its measured parts. ``ticks``:
    the flight's controller ticks joined with a state; ``sim_s``: sim time of the last one
    since the first, s; ``recording``: the recorder's file (None without a recorder)."""

    controller: str
    trajectory: str
    result: Result
    diverged_at_s: float | None = None  # sim s from the first tick
    reason: str | None = None  # why it diverged or was cut short
    limit: str | None = None  # the broken limit, "<metric> <value> <op> <limit>"
    broke: str | None = None  # what broke (ground.limits.BROKE_KINDS)
    tracking: Tracking = field(default_factory=Tracking)
    rotors: Rotors = field(default_factory=Rotors)
    solver: Solver = field(default_factory=Solver)
    timing: Timing = field(default_factory=Timing)
    ticks: int = 0
    sim_s: float = 0.0
    safety: Safety = field(default_factory=Safety)
    recording: str | None = None

    @property
    def succeeded(self) -> bool:
        """Flew the whole mission within its limits."""
        return self.result == Result.COMPLETED

    def to_row(self) -> dict[str, Any]:
        """The campaign's flat row: every value as computed (NaN stays NaN), columns named
        by the JSON key path joined with '_' (``solve_ms_p50``), in the JSON's order."""
        return {"_".join(path): _plain(self._get(attr)) for path, attr in LAYOUT}

    def json_dict(self) -> dict[str, Any]:
        """The JSON object (nested as ``fly --json`` prints it; NaN and inf as None)."""
        out: dict[str, Any] = {}
        for path, attr in LAYOUT:
            node = out
            for key in path[:-1]:
                node = node.setdefault(key, {})
            node[path[-1]] = _finite(_plain(self._get(attr)))
        return out

    def to_json(self) -> str:
        """The one line ``fly --json`` and ``report --json`` print."""
        return json.dumps(self.json_dict(), allow_nan=False)

    @classmethod
    def from_json(cls, data: str | dict[str, Any]) -> FlightSummary:
        """The summary of a :meth:`to_json` text or its parsed object. Keys a file written
        before lacks take their part's default; ValueError for what is not a summary."""
        obj = json.loads(data) if isinstance(data, str) else data
        if not isinstance(obj, dict):
            raise ValueError(f"a flight summary is a JSON object, got {type(obj).__name__}")
        missing = [k for k in REQUIRED if k not in obj]
        if missing:
            raise ValueError(f"not a flight summary: no {missing[0]!r}")
        try:
            result = Result(obj["result"])
        except ValueError:
            raise ValueError(f"not a flight result: {obj['result']!r}") from None
        values: dict[str, dict[str, Any]] = {"": {}, **{p: {} for p in PARTS}}
        for path, attr in LAYOUT:
            node: Any = obj
            for key in path:
                node = node.get(key, _MISSING) if isinstance(node, dict) else _MISSING
            if node is not _MISSING:
                part, _, name = attr.rpartition(".")
                values[part][name] = node
        values[""]["result"] = result
        for part in sorted(PARTS, key=len, reverse=True):  # the innermost first
            outer, _, name = part.rpartition(".")
            values[outer][name] = PARTS[part](**values[part])
        return cls(**values[""])

    def _get(self, attr: str) -> Any:
        value: Any = self
        for name in attr.split("."):
            value = getattr(value, name)
        return value


_MISSING = object()


def _plain(value: Any) -> Any:
    """A Result as its text; anything else as it is."""
    return value.value if isinstance(value, Result) else value


def _finite(value: Any) -> Any:
    return None if isinstance(value, float) and not math.isfinite(value) else value
