"""A campaign case's private config directory: the base config with the case's values written in
and the bus on free loopback ports, so that each case is a fresh stack that no other sees.

The files the case changes are re-emitted from their parsed TOML (comments are not kept);
the others are copied byte for byte. :func:`config_texts` / :func:`write_config_texts` turn a
directory into the ``{file name: text}`` mapping a results row carries, and back.
"""

from __future__ import annotations

import copy
import json
import math
import re
import tomllib
from pathlib import Path

import numpy as np

from messages.config import free_local_ports

BUS_ROLES = ("simulator", "flight", "ground", "recorder")
_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def seed_words(seed: int) -> tuple[int, int]:
    """(gust_seed, noise_seed) of campaign seed ``seed``: independent streams per seed."""
    gust, noise = np.random.SeedSequence(seed).generate_state(2)
    return int(gust), int(noise)


def case_overrides(spec: dict) -> dict[str, dict]:
    """Every config value a case sets: ``{file: {dotted key: value}}``."""
    out = copy.deepcopy(spec["overrides"])
    timing = out.setdefault("timing.toml", {})
    timing["mode"] = spec["clock"]
    if spec["controller"] is not None:
        out.setdefault("controller.toml", {})["controller"] = spec["controller"]
    if spec["seed"] is not None:
        gust, noise = seed_words(spec["seed"])
        sim = out.setdefault("sim.toml", {})
        sim["disturbances.gust_seed"], sim["disturbances.noise_seed"] = gust, noise
    return out


PRESET_FILES = ("controller.toml", "timing.toml")  # where a case's preset applies (as --preset)


def case_config_texts(base_texts: dict[str, str], spec: dict) -> dict[str, str]:
    """The case's config files ``{name: text}``: the base files with the case's values written
    in (and its preset merged into controller.toml and timing.toml, as ``--preset`` does);
    bus ports as in the base."""
    texts = dict(base_texts)
    edits = case_overrides(spec)
    if spec["preset"] is not None:
        for file in PRESET_FILES:
            edits.setdefault(file, {})
    for file, values in edits.items():
        data = tomllib.loads(texts[file])
        if file in PRESET_FILES and spec["preset"] in data.get("presets", {}):
            data = merge_preset(data, spec["preset"])
        for dotted, value in values.items():
            set_dotted(data, dotted, value)
        texts[file] = dump_toml(data)
    return texts


def assign_bus_ports(config_dir: Path) -> list[int]:
    """Point bus.toml's ``[nodes]`` endpoints at free loopback ports; the ports."""
    path = config_dir / "bus.toml"
    text = path.read_text()
    ports = free_local_ports(len(BUS_ROLES))
    for role, port in zip(BUS_ROLES, ports, strict=True):
        text, n = re.subn(
            rf'(?m)^{role}\s*=\s*"tcp/[^"]*"', f'{role} = "tcp/127.0.0.1:{port}"', text
        )
        if n != 1:
            raise ValueError(f"{path}: no [nodes] {role} endpoint to replace")
    path.write_text(text)
    return ports


def merge_preset(data: dict, preset: str) -> dict:
    """controller.toml with ``[presets.<preset>]`` applied on top (as the config loader does);
    the presets stay in the file, the flight controller runs the merged base values."""
    return _deep_merge(data, data["presets"][preset])


def _deep_merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def set_dotted(data: dict, dotted: str, value) -> None:
    node = data
    *parents, last = dotted.split(".")
    for part in parents:
        node = node[part]
    node[last] = value


def config_texts(config_dir: Path) -> dict[str, str]:
    """``{file name: text}`` of every TOML file of a config directory."""
    return {p.name: p.read_text() for p in sorted(Path(config_dir).glob("*.toml"))}


def write_config_texts(texts: dict[str, str], dest: Path) -> Path:
    """A config directory from ``{name: text}`` (a task's or a row's ``config_json``), its bus
    on fresh loopback ports."""
    dest.mkdir(parents=True, exist_ok=True)
    for name, text in texts.items():
        if "/" in name or not name.endswith(".toml"):
            raise ValueError(f"config_json: {name!r} is not a config file name")
        (dest / name).write_text(text)
    assign_bus_ports(dest)
    return dest


# --------------------------------------------------------------------------- TOML out
def dump_toml(data: dict) -> str:
    """TOML text of a parsed TOML document (tables, arrays of tables, scalars, arrays)."""
    lines: list[str] = []
    _emit_table(data, [], lines)
    return "\n".join(lines).lstrip("\n") + "\n"


def _emit_table(table: dict, path: list[str], lines: list[str]) -> None:
    scalars = {k: v for k, v in table.items() if not _is_table(v) and not _is_table_array(v)}
    if path and (scalars or not table):
        lines += ["", f"[{'.'.join(map(_key, path))}]"]
    lines += [f"{_key(k)} = {_value(v)}" for k, v in scalars.items()]
    for k, v in table.items():
        if _is_table(v):
            _emit_table(v, [*path, k], lines)
        elif _is_table_array(v):
            for item in v:  # nested values of an item are written inline
                lines += ["", f"[[{'.'.join(map(_key, [*path, k]))}]]"]
                lines += [f"{_key(ik)} = {_value(iv)}" for ik, iv in item.items()]


def _is_table(v) -> bool:
    return isinstance(v, dict)


def _is_table_array(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(i, dict) for i in v)


def _key(k: str) -> str:
    return k if _BARE_KEY.match(k) else json.dumps(k)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(_value(i) for i in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(i)}" for k, i in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} {v!r} as TOML")
