"""A trajectory by kind and parameters: the one spec of ``tandem-gcs fly``'s arguments, a
campaign's ``[trajectories.NAME]`` table and the case's JSON, and what they fly.

:class:`TrajectorySpec` comes from the CLI (:meth:`~TrajectorySpec.from_args`), a campaign
table (:meth:`~TrajectorySpec.from_toml`) or a case's JSON (:meth:`~TrajectorySpec.from_dict`),
gives back the ``fly`` arguments that fly it by hand (:meth:`~TrajectorySpec.to_args`), and
builds the :mod:`ground.trajectories` object and the :class:`~ground.flight.FlightOptions`
(:meth:`~TrajectorySpec.build`, :meth:`~TrajectorySpec.options`). Parameters, by their
campaign names (``fly --NAME``): radius m, period s, climb m/s, duration s, size m, x y z m
(a line's end, z up), speed m/s, blend s (the blend-in from the payload; 0: the paper's step
start).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from ground.csv_mission import CsvError, load_waypoints_csv
from ground.flight import DEFAULT_BLEND_S, FlightOptions, UsageError
from ground.trajectories import Figure8, Hold, Spiral, Trajectory

# kind -> parameter -> default (``fly``'s defaults too); csv: a file's waypoints, fly only
KINDS: dict[str, dict[str, float]] = {
    "spiral": {"radius": 1.0, "period": 20.0, "climb": 0.1, "duration": 30.0, "blend": 5.0},
    "figure8": {"size": 1.0, "period": 20.0, "duration": 30.0, "blend": 5.0},
    "hover": {"duration": 10.0},
    "line": {"x": 0.0, "y": 0.0, "z": 0.5, "speed": 0.2},
    "csv": {"blend": DEFAULT_BLEND_S},
}
CAMPAIGN_KINDS = ("spiral", "figure8", "hover", "line")  # a campaign names no file
POSITIVE = ("radius", "period", "duration", "size", "speed")
LINE_END = ("x", "y", "z")
UNITS = {"radius": "m", "period": "s", "climb": "m/s", "duration": "s", "size": "a, m",
         "speed": "m/s"}  # fmt: skip


class SpecError(ValueError):
    """A parameter that cannot be flown: ``param`` (None: the kind) and why."""

    def __init__(self, param: str | None, why: str):
        super().__init__(why)
        self.param, self.why = param, why


@dataclass(frozen=True)
class TrajectorySpec:
    """``kind`` (:data:`KINDS`) and every one of its ``params`` (floats, in the order given,
    then the defaults); ``file``: a csv's path; ``blend_fits``: lengthen a blend the vehicle
    cannot fly from where the payload is (``fly`` without ``--blend``)."""

    kind: str
    params: dict[str, float] = field(default_factory=dict)
    file: str | None = None
    blend_fits: bool = False

    @classmethod
    def of(cls, kind: str, **params: float) -> TrajectorySpec:
        """``kind`` with ``params`` given and the rest at their defaults (unchecked)."""
        return cls(kind, {**params, **{k: v for k, v in KINDS[kind].items() if k not in params}})

    @classmethod
    def from_toml(cls, table: dict[str, Any]) -> TrajectorySpec:
        """A campaign's ``[trajectories.NAME]`` table; SpecError naming the bad key."""
        kind = table.get("kind")
        if kind not in CAMPAIGN_KINDS:
            raise SpecError("kind", f"{kind!r} is not one of {list(CAMPAIGN_KINDS)}")
        allowed = KINDS[kind]
        for param, value in table.items():
            if param == "kind":
                continue
            if param not in allowed:
                raise SpecError(
                    param, f"unknown parameter of a {kind} (allowed: {', '.join(allowed)})"
                )
            if not _is_number(value) or not math.isfinite(value):
                raise SpecError(param, f"expected a finite number, got {value!r}")
            if param in POSITIVE and value <= 0:
                raise SpecError(param, f"must be positive, got {value}")
            if param == "blend" and value < 0:
                raise SpecError(param, "must be >= 0 (0 = step start)")
        params = {k: v for k, v in table.items() if k != "kind"}
        return cls.from_dict({"kind": kind, **params})

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrajectorySpec:
        """A case's JSON trajectory (:meth:`to_dict`; its ``name`` is the campaign's)."""
        kind = data["kind"]
        given = {k: float(v) for k, v in data.items() if k not in ("kind", "name")}
        return cls.of(kind, **given)

    @classmethod
    def from_args(cls, args) -> TrajectorySpec:
        """``fly``'s subcommand and its arguments; UsageError (exit 2) for a value that
        cannot be flown, before anything is sent."""
        kind = args.trajectory
        if kind not in KINDS or kind == "hover":
            raise UsageError(f"unknown trajectory {kind}")
        if not args.no_blend and kind != "line" and args.blend is not None:
            _positive("blend", args.blend)
        names = [p for p in KINDS[kind] if p != "blend"]
        for name in names:
            if name in POSITIVE:
                _positive(name, getattr(args, name))
        if kind == "spiral" and not math.isfinite(args.climb):
            raise UsageError(f"--climb must be a finite number, got {args.climb}")
        params = {name: getattr(args, name) for name in names}
        if kind != "line":
            blend = DEFAULT_BLEND_S if args.blend is None else args.blend
            params["blend"] = 0.0 if args.no_blend else blend
        return cls(kind, params, getattr(args, "file", None), blend_fits=args.blend is None)

    def to_dict(self) -> dict[str, Any]:
        """The case's JSON trajectory: ``kind`` and every parameter."""
        return {"kind": self.kind, **self.params}

    def to_args(self) -> list[str] | None:
        """The ``tandem-gcs fly`` arguments that fly it (None for a hover: ``fly`` has no
        subcommand for it)."""
        if self.kind == "hover":
            return None
        args = ["fly", self.kind]
        if self.kind == "csv":
            args.append(str(self.file))
        if self.kind == "line":
            args += [repr(self.params[a]) for a in LINE_END]
        for name in KINDS[self.kind]:
            if name not in LINE_END and name != "blend":
                args += [f"--{name}", repr(self.params[name])]
        if self.kind != "line":
            blend = self.params["blend"]
            args += ["--no-blend"] if blend == 0 else ["--blend", repr(blend)]
        return args

    @property
    def blend_s(self) -> float | None:
        """The blend-in, s; None: start where the trajectory starts (0, a hover, a line)."""
        blend = self.params.get("blend", 0.0)
        return None if blend == 0.0 else blend

    def build(self, hover_at_m: tuple[float, float, float] | None = None) -> Trajectory | None:
        """The trajectory before blending; None for a line (:meth:`options` names its end:
        it starts where the payload is). ``hover_at_m``: where a hover holds (the configured
        start pose). UsageError for a csv that cannot be read."""
        p = self.params
        if self.kind == "spiral":
            return Spiral(p["radius"], p["period"], p["climb"], p["duration"])
        if self.kind == "figure8":
            return Figure8(p["size"], p["period"], p["duration"])
        if self.kind == "hover":
            if hover_at_m is None:
                raise UsageError("a hover needs the position it holds")
            return Hold(hover_at_m, p["duration"])
        if self.kind == "csv":
            try:
                return load_waypoints_csv(str(self.file))
            except CsvError as exc:
                raise UsageError(str(exc)) from None
        return None

    def options(self, **how: Any) -> FlightOptions:
        """The :class:`FlightOptions` that fly it; ``how``: the rest (controller, timeouts,
        preset)."""
        line = self.kind == "line"
        return FlightOptions(
            trajectory=self.kind,
            blend_s=self.blend_s,
            blend_fits=self.blend_fits,
            line_to=(self.params["x"], self.params["y"], self.params["z"]) if line else None,
            line_speed_m_s=self.params["speed"] if line else KINDS["line"]["speed"],
            **how,
        )


def add_arguments(parser, kind: str) -> None:
    """``fly KIND``'s parameters (a line's end X Y Z, a csv's file, the rest ``--NAME`` with
    its default); the blend options are every kind's (the CLI's)."""
    if kind == "line":
        for axis in LINE_END:
            parser.add_argument(axis, type=float, metavar=axis.upper())
    if kind == "csv":
        parser.add_argument("file", help="CSV path")
    for name, default in KINDS[kind].items():
        if name not in LINE_END and name != "blend":
            help_ = f"{UNITS[name]} (default {default:g})"
            parser.add_argument(f"--{name}", type=float, default=default, help=help_)


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise UsageError(f"--{name} must be a positive number, got {value}")


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)
