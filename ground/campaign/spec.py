"""Campaign files: a scenario matrix in TOML, validated and expanded into cases.

A campaign file (see ``campaigns/*.toml``)::

    [campaign]
    name = "robustness"          # required: names the results
    repetitions = 1              # each case flown this many times (same config: identical in
                                 # lockstep, independent samples in real time)
    wall_timeout_s = 300         # per case: give up on a flight after this many wall seconds
    start_timeout_s = 180        # per case: wait this long for every node's heartbeat (a first
                                 # start after an install compiles the numba kernels: minutes)

    [axes]                       # cross product of the listed values
    controller = ["mpc", "lqr"]
    trajectory = ["spiral_step"] # names of [trajectories.NAME] tables (or "spiral", "figure8")
    "plant.payload_mass" = [0.8, 1.0, 1.2]

    [fixed]                      # the same keys as [axes], one value each, for every case
    seed = 1

    [trajectories.spiral_step]      # ground.trajectory_spec: kinds, parameters, defaults
    kind = "spiral"              # spiral | figure8 | hover | line
    duration = 30.0
    blend = 0.0                  # s; 0 = the paper's step start

    [[cases]]                    # optional: a list of rows, each flown with every [axes] combination
    label = "wind 1 N"           # optional row name (an axis column, not part of the case)
    "disturbances.wind_force_payload_n" = [1.0, 0.0, 0.0]

The cases are every ``[[cases]]`` row (or one empty row) times the cross product of
``[axes]``, each with ``[fixed]``; a key a row leaves out keeps the base config's value
(``(base)`` in the report). Keys of ``[axes]``, ``[fixed]`` and ``[[cases]]`` rows:

- ``controller``: "mpc" or "lqr" (controller.toml ``controller``);
- ``preset``: a controller.toml ``[presets.NAME]`` merged into the case's controller.toml,
  or "default" for none;
- ``clock``: "lockstep" (the default for every case) or "realtime" (timing.toml ``mode``);
- ``seed``: integer >= 0; sim.toml's ``gust_seed`` and ``noise_seed`` become the two words of
  ``numpy.random.SeedSequence(seed).generate_state(2)`` (independent streams per seed);
- ``trajectory``: a trajectory name;
- ``plant.KEY`` / ``disturbances.KEY``: sim.toml's ``[plant]`` / ``[disturbances]`` value;
- ``FILE.toml:DOTTED.KEY``: any value of any config file, e.g. ``"controller.toml:horizon"``.

Config keys must exist in the base config directory and values must have the base value's
type (arrays: the same length). Ranges are the nodes' own checks: a case whose config a node
refuses becomes a row with the node's error as its reason. Every :class:`CampaignError`
names the campaign file and the key.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ground.trajectory_spec import SpecError, TrajectorySpec
from messages.dialect import CONTROLLER_IDS

CONTROLLERS = tuple(CONTROLLER_IDS)  # the control laws tandem-fc knows ("mpc", "lqr")
CLOCKS = ("lockstep", "realtime")
DEFAULT_PRESET = "default"
SHORTHAND_TABLES = {"plant": "sim.toml", "disturbances": "sim.toml"}
SPECIAL_KEYS = ("controller", "preset", "clock", "seed", "trajectory")
LABEL_KEY = "label"  # [[cases]] only: a name for the row in tables and figures (not in the spec)
SEEDED_KEYS = {("sim.toml", "disturbances.gust_seed"), ("sim.toml", "disturbances.noise_seed")}

BUILTIN_TRAJECTORIES = ("spiral", "figure8")  # named without a [trajectories] table
START_TIMEOUT_S = 180.0
CAMPAIGN_KEYS = {
    "name": str,
    "description": str,
    "repetitions": int,
    "wall_timeout_s": float,
    "start_timeout_s": float,
}


class CampaignError(ValueError):
    """A campaign file is invalid; the message names the file and the key."""


@dataclass(frozen=True)
class Case:
    """One flight of a campaign.

    ``axes``: the value of every axis for this case (the table's axis columns);
    ``spec``: everything that defines the flight (controller, preset, clock, seed, trajectory
    with its parameters, config overrides per file, repetition), JSON-ready;
    ``case_id``: a digest of ``spec`` and the base config, stable across runs and orderings.
    """

    case_id: str
    index: int
    axes: dict
    spec: dict


@dataclass(frozen=True)
class Campaign:
    """A parsed campaign: settings and its expanded cases (in file order)."""

    path: Path
    name: str
    description: str
    repetitions: int
    wall_timeout_s: float
    start_timeout_s: float
    axis_names: tuple[str, ...]
    cases: tuple[Case, ...] = field(default_factory=tuple)


def load_campaign(path: str | Path, config_dir: str | Path) -> Campaign:
    """Parse, validate and expand the campaign file ``path`` against the base ``config_dir``."""
    path = Path(path)
    where = str(path)
    if not path.is_file():
        raise CampaignError(f"{where}: file not found")
    try:
        raw = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise CampaignError(f"{where}: invalid TOML: {exc}") from None
    base = BaseConfig(Path(config_dir))
    unknown = sorted(set(raw) - {"campaign", "axes", "fixed", "cases", "trajectories"})
    if unknown:
        raise CampaignError(
            f"{where}: {unknown[0]}: unknown table (allowed: campaign, axes, fixed, cases, "
            "trajectories)"
        )
    settings = _campaign_settings(raw.get("campaign"), where)
    trajectories = _trajectories(raw.get("trajectories", {}), where)
    fixed = _table(raw.get("fixed", {}), where, "fixed")
    for key, value in fixed.items():
        _check_value(key, value, where, f"fixed.{key}", base, trajectories)

    listed = _listed_cases(raw, where, base, trajectories)
    axes = _table(raw.get("axes", {}), where, "axes")
    for key, values in axes.items():
        if not isinstance(values, list) or not values:
            raise CampaignError(f"{where}: axes.{key}: expected a non-empty array of values")
        for i, value in enumerate(values):
            _check_value(key, value, where, f"axes.{key}[{i}]", base, trajectories)
    listed_keys = dict.fromkeys(k for r in listed for k in r)
    for i, row in enumerate(listed):
        both = sorted(set(row) & set(axes))
        if both:
            raise CampaignError(
                f"{where}: cases[{i}].{both[0]}: also an axis; give it in one place"
            )
    axis_names = tuple(listed_keys) + tuple(axes)
    rows = [
        {**row, **dict(zip(axes, combo, strict=True))}
        for row in listed
        for combo in itertools.product(*axes.values())
    ]
    clash = sorted(set(fixed) & set(axis_names))
    if clash:
        raise CampaignError(f"{where}: fixed.{clash[0]}: also an axis; give it in one place")
    keys = {**{k: "cases" for k in listed_keys}, **{k: "axes" for k in axes}}
    keys.update({k: "fixed" for k in fixed})
    for key, table in keys.items():
        if "seed" in keys and config_target(key) in SEEDED_KEYS:
            raise CampaignError(f"{where}: {table}.{key}: set by seed; give one or the other")

    cases: list[Case] = []
    seen: dict[str, int] = {}  # case id -> its index
    for row in rows:
        values = {**fixed, **row}
        if "trajectory" not in values:
            raise CampaignError(
                f"{where}: trajectory: every case needs one (an axis, [fixed] or each [[cases]])"
            )
        for rep in range(settings["repetitions"]):
            spec = case_spec(values, trajectories, base, rep)
            case_id = _case_id(spec, base.digest)
            if case_id in seen:
                raise CampaignError(
                    f"{where}: cases: case {len(cases)} repeats case {seen[case_id]} "
                    f"({json.dumps(row)})"
                )
            seen[case_id] = len(cases)
            axes_row = {k: row[k] for k in axis_names if k in row}
            if settings["repetitions"] > 1:
                axes_row["repetition"] = rep
            cases.append(Case(case_id, len(cases), axes_row, spec))
    if settings["repetitions"] > 1:
        axis_names = (*axis_names, "repetition")
    return Campaign(
        path=path,
        name=settings["name"],
        description=settings["description"],
        repetitions=settings["repetitions"],
        wall_timeout_s=settings["wall_timeout_s"],
        start_timeout_s=settings["start_timeout_s"],
        axis_names=axis_names,
        cases=tuple(cases),
    )


def _listed_cases(raw: dict, where: str, base: BaseConfig, trajectories: dict) -> list[dict]:
    """The ``[[cases]]`` rows, checked; ``[{}]`` (one empty row) when there are none."""
    if "cases" not in raw:
        return [{}]
    listed = raw["cases"]
    if not isinstance(listed, list) or not listed or not all(isinstance(c, dict) for c in listed):
        raise CampaignError(f"{where}: cases: expected a non-empty array of tables [[cases]]")
    for i, row in enumerate(listed):
        for key, value in row.items():
            if key == LABEL_KEY:
                if not isinstance(value, str) or not value:
                    raise CampaignError(f"{where}: cases[{i}].label: expected a non-empty string")
                continue
            _check_value(key, value, where, f"cases[{i}].{key}", base, trajectories)
    return [dict(row) for row in listed]


def case_spec(values: dict, trajectories: dict, base: BaseConfig, repetition: int) -> dict:
    """The JSON-ready spec of one case from its key -> value mapping."""
    overrides: dict[str, dict] = {}
    for key, value in values.items():
        if key in SPECIAL_KEYS or key == LABEL_KEY:
            continue
        file, dotted = config_target(key)
        overrides.setdefault(file, {})[dotted] = value
    preset = values.get("preset", DEFAULT_PRESET)
    traj_name = values["trajectory"]
    return {
        "controller": values.get("controller"),
        "preset": None if preset == DEFAULT_PRESET else preset,
        "clock": values.get("clock", "lockstep"),
        "seed": values.get("seed"),
        "trajectory": {"name": traj_name, **trajectories[traj_name]},
        "overrides": {f: dict(sorted(o.items())) for f, o in sorted(overrides.items())},
        "repetition": repetition,
    }


def config_target(key: str) -> tuple[str, str]:
    """(config file, dotted key inside it) that a campaign key sets."""
    if ":" in key:
        file, dotted = key.split(":", 1)
        return file, dotted
    table = key.split(".", 1)[0]
    return SHORTHAND_TABLES.get(table, ""), key


def _case_id(spec: dict, base_digest: str) -> str:
    text = json.dumps({"spec": spec, "config": base_digest}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


class BaseConfig:
    """The base config directory: parsed TOML files and a digest of their content."""

    def __init__(self, directory: Path):
        if not directory.is_dir():
            raise CampaignError(f"{directory}: config directory not found")
        self.directory = directory
        self.files: dict[str, dict] = {}
        digest = hashlib.sha256()
        for p in sorted(directory.glob("*.toml")):
            text = p.read_text()
            digest.update(p.name.encode() + b"\0" + text.encode() + b"\0")
            try:
                self.files[p.name] = tomllib.loads(text)
            except tomllib.TOMLDecodeError as exc:
                raise CampaignError(f"{p}: invalid TOML: {exc}") from None
        self.digest = digest.hexdigest()

    def lookup(self, file: str, dotted: str):
        """The base value at ``dotted`` in ``file``; KeyError naming what is missing."""
        if file not in self.files:
            raise KeyError(f"no {file} in {self.directory}")
        node = self.files[file]
        for part in dotted.split("."):
            if not isinstance(node, dict) or part not in node:
                raise KeyError(f"{file} has no key {dotted}")
            node = node[part]
        return node

    def presets(self) -> list[str]:
        return sorted(self.files.get("controller.toml", {}).get("presets", {}))


def _campaign_settings(raw, where: str) -> dict:
    if raw is None:
        raise CampaignError(f"{where}: campaign: missing required table [campaign] (name = ...)")
    raw = _table(raw, where, "campaign")
    unknown = sorted(set(raw) - set(CAMPAIGN_KEYS))
    if unknown:
        raise CampaignError(
            f"{where}: campaign.{unknown[0]}: unknown key (allowed: {', '.join(CAMPAIGN_KEYS)})"
        )
    out: dict[str, Any] = {
        "description": "",
        "repetitions": 1,
        "wall_timeout_s": 300.0,
        "start_timeout_s": START_TIMEOUT_S,
    }
    for key, value in raw.items():
        kind = CAMPAIGN_KEYS[key]
        if kind is float and _is_number(value):
            value = float(value)
        if not isinstance(value, kind) or isinstance(value, bool):
            raise CampaignError(
                f"{where}: campaign.{key}: expected a {kind.__name__}, got {value!r}"
            )
        out[key] = value
    if "name" not in out:
        raise CampaignError(f"{where}: campaign.name: missing required key")
    if not out["name"].strip() or "/" in out["name"]:
        raise CampaignError(f"{where}: campaign.name: must be a non-empty name without '/'")
    if out["repetitions"] < 1:
        raise CampaignError(
            f"{where}: campaign.repetitions: must be >= 1, got {out['repetitions']}"
        )
    for key in ("wall_timeout_s", "start_timeout_s"):
        if not (math.isfinite(out[key]) and out[key] > 0):
            raise CampaignError(f"{where}: campaign.{key}: must be a positive number")
    return out


def _trajectories(raw, where: str) -> dict[str, dict]:
    """Every trajectory a case may name: the builtins and the file's tables
    (:meth:`TrajectorySpec.from_toml`), each its JSON spec with every parameter."""
    raw = _table(raw, where, "trajectories")
    out = {name: TrajectorySpec.of(name).to_dict() for name in BUILTIN_TRAJECTORIES}
    for name, spec in raw.items():
        key = f"trajectories.{name}"
        try:
            out[name] = TrajectorySpec.from_toml(_table(spec, where, key)).to_dict()
        except SpecError as exc:
            raise CampaignError(f"{where}: {key}.{exc.param}: {exc.why}") from None
    return out


def _check_value(key, value, where, dotted, base: BaseConfig, trajectories) -> None:
    if key == "controller":
        if value not in CONTROLLERS:
            raise CampaignError(f"{where}: {dotted}: {value!r} is not one of {list(CONTROLLERS)}")
    elif key == "clock":
        if value not in CLOCKS:
            raise CampaignError(f"{where}: {dotted}: {value!r} is not one of {list(CLOCKS)}")
    elif key == "preset":
        known = [DEFAULT_PRESET, *base.presets()]
        if value not in known:
            raise CampaignError(
                f"{where}: {dotted}: {value!r} is not a controller.toml preset (known: {known})"
            )
    elif key == "seed":
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise CampaignError(f"{where}: {dotted}: expected an integer >= 0, got {value!r}")
    elif key == "trajectory":
        if value not in trajectories:
            raise CampaignError(
                f"{where}: {dotted}: unknown trajectory {value!r} "
                f"(known: {', '.join(sorted(trajectories))})"
            )
    else:
        file, inner = config_target(key)
        if not file:
            raise CampaignError(
                f"{where}: {dotted}: unknown key (use {', '.join(SPECIAL_KEYS)}, plant.KEY, "
                "disturbances.KEY or FILE.toml:KEY)"
            )
        try:
            current = base.lookup(file, inner)
        except KeyError as exc:
            raise CampaignError(f"{where}: {dotted}: {exc.args[0]}") from None
        problem = _type_mismatch(current, value)
        if problem:
            raise CampaignError(f"{where}: {dotted}: {problem} (base {file} has {current!r})")


def _type_mismatch(current, value) -> str | None:
    if isinstance(current, dict):
        return "is a table in the config; set its keys one by one"
    if isinstance(current, bool) or isinstance(value, bool):
        return None if type(current) is type(value) else f"expected true or false, got {value!r}"
    if _is_number(current):
        if not _is_number(value) or (isinstance(current, int) and not isinstance(value, int)):
            kind = "an integer" if isinstance(current, int) else "a number"
            return f"expected {kind}, got {value!r}"
        if isinstance(value, float) and not math.isfinite(value):
            return f"must be finite, got {value!r}"
        return None
    if isinstance(current, list):
        if not isinstance(value, list):
            return f"expected an array, got {value!r}"
        if current and len(value) != len(current):
            return f"expected {len(current)} elements, got {len(value)}"
        for c, v in zip(current, value, strict=False):
            problem = _type_mismatch(c, v)
            if problem:
                return problem
        return None
    if isinstance(current, str):
        return None if isinstance(value, str) else f"expected a string, got {value!r}"
    return None if type(current) is type(value) else f"expected {type(current).__name__}"


def _table(raw, where: str, key: str) -> dict:
    if not isinstance(raw, dict):
        raise CampaignError(f"{where}: {key}: expected a table")
    return raw


def _is_number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)
