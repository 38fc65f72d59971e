"""Campaign files, case expansion, case configs, the results table and the report (no stacks;
the flights are in tests/test_campaign_stacks.py)."""

from __future__ import annotations

import json
import subprocess
import tomllib
from pathlib import Path

import pytest

from ground.campaign.config import (
    case_config_texts,
    config_texts,
    dump_toml,
    seed_words,
    write_config_texts,
)
from ground.campaign.report import write_report
from ground.campaign.results import ResultsTable
from ground.campaign.spec import CampaignError, load_campaign
from tests.sil import BIN, ROOT

CONFIG = ROOT / "config"
GOOD = """
[campaign]
name = "t"

[axes]
controller = ["mpc", "lqr"]
"plant.payload_mass" = [0.9, 1.0, 1.1]
seed = [1, 2]

[fixed]
trajectory = "short"
preset = "paper"

[trajectories.short]
kind = "spiral"
duration = 4.0
blend = 0.0
"""


def write(tmp_path: Path, text: str, name: str = "c.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_cross_product_in_file_order_with_stable_ids(tmp_path):
    c = load_campaign(write(tmp_path, GOOD), CONFIG)
    assert len(c.cases) == 12 and c.axis_names == ("controller", "plant.payload_mass", "seed")
    assert [case.axes for case in c.cases[:3]] == [
        {"controller": "mpc", "plant.payload_mass": 0.9, "seed": 1},
        {"controller": "mpc", "plant.payload_mass": 0.9, "seed": 2},
        {"controller": "mpc", "plant.payload_mass": 1.0, "seed": 1},
    ]
    assert len({case.case_id for case in c.cases}) == 12
    spec = c.cases[0].spec
    assert spec["trajectory"] == {
        "name": "short",
        "kind": "spiral",
        "radius": 1.0,
        "period": 20.0,
        "climb": 0.1,
        "duration": 4.0,
        "blend": 0.0,
    }
    assert spec["preset"] == "paper" and spec["clock"] == "lockstep"
    # the same case keeps its id when the axis values are reordered or listed explicitly
    reordered = GOOD.replace("[0.9, 1.0, 1.1]", "[1.1, 0.9]").replace('["mpc", "lqr"]', '["lqr"]')
    ids = {frozenset(k.axes.items()): k.case_id for k in c.cases}
    for case in load_campaign(write(tmp_path, reordered, "r.toml"), CONFIG).cases:
        assert ids[frozenset(case.axes.items())] == case.case_id
    listed = """
[campaign]
name = "t"
[fixed]
preset = "paper"
[trajectories.short]
kind = "spiral"
duration = 4.0
blend = 0.0
[[cases]]
controller = "lqr"
"plant.payload_mass" = 1.1
seed = 2
trajectory = "short"
"""
    # a [[cases]] row with the same values is the same case (trajectory moved from [fixed])
    one = load_campaign(write(tmp_path, listed, "l.toml"), CONFIG).cases
    assert len(one) == 1
    key = frozenset({"controller": "lqr", "plant.payload_mass": 1.1, "seed": 2}.items())
    assert one[0].case_id == ids[key]


def test_case_ids_change_with_the_base_config(tmp_path):
    other = tmp_path / "config"
    other.mkdir()
    for name, text in config_texts(CONFIG).items():
        (other / name).write_text(text)
    path = write(tmp_path, GOOD)
    same = [k.case_id for k in load_campaign(path, other).cases]
    assert same == [k.case_id for k in load_campaign(path, CONFIG).cases]
    (other / "bounds.toml").write_text((other / "bounds.toml").read_text() + "\n# edited\n")
    assert set(same).isdisjoint(k.case_id for k in load_campaign(path, other).cases)


def test_repetitions_are_cases_of_their_own(tmp_path):
    text = GOOD.replace('name = "t"', 'name = "t"\nrepetitions = 3')
    c = load_campaign(write(tmp_path, text), CONFIG)
    assert len(c.cases) == 36 and c.axis_names[-1] == "repetition"
    assert [k.axes["repetition"] for k in c.cases[:3]] == [0, 1, 2]


def test_case_config_carries_every_value_of_the_case(tmp_path):
    text = GOOD.replace('preset = "paper"', 'preset = "paper"\nclock = "realtime"')
    text = text.replace("seed = [1, 2]", 'seed = [7]\n"controller.toml:horizon" = [8]')
    text = text.replace(
        '"plant.payload_mass" = [0.9, 1.0, 1.1]', '"plant.quad_inertia" = [[0.85, 0.85, 1.0]]'
    )
    case = next(
        k
        for k in load_campaign(write(tmp_path, text), CONFIG).cases
        if k.axes["controller"] == "lqr"
    )
    texts = case_config_texts(config_texts(CONFIG), case.spec)
    sim = tomllib.loads(texts["sim.toml"])
    ctrl = tomllib.loads(texts["controller.toml"])
    assert sim["plant"]["quad_inertia"] == [0.85, 0.85, 1.0]
    gust, noise = seed_words(7)
    assert (sim["disturbances"]["gust_seed"], sim["disturbances"]["noise_seed"]) == (gust, noise)
    assert gust != noise and seed_words(8) != (gust, noise)
    assert ctrl["controller"] == "lqr" and ctrl["horizon"] == 8
    assert ctrl["envelope"]["enabled"] is False  # the paper preset, merged
    assert tomllib.loads(texts["timing.toml"])["mode"] == "realtime"
    # untouched files are the base files byte for byte
    assert texts["vehicle.toml"] == (CONFIG / "vehicle.toml").read_text()
    # written out, the bus is on private ports, distinct from the base's and another case's
    a = write_config_texts(texts, tmp_path / "a")
    b = write_config_texts(texts, tmp_path / "b")
    nodes = [tomllib.loads((d / "bus.toml").read_text())["nodes"] for d in (CONFIG, a, b)]
    assert len({e for n in nodes for e in n.values()}) == 12


def test_toml_writer_round_trips_every_config_file():
    for name, text in config_texts(CONFIG).items():
        data = tomllib.loads(text)
        assert tomllib.loads(dump_toml(data)) == data, name
    tricky = {"a": [{"x": 1, "y": {"z": [1.5, 2]}}], "k e": 'q"\\\n', "t": {"u": {"v": True}}}
    assert tomllib.loads(dump_toml(tricky)) == tricky


BAD = [
    ("[campaign]\nname = 'x'\n[axis]\n", "axis: unknown table"),
    ("[axes]\ncontroller = ['mpc']\n", "campaign: missing required table"),
    ("[campaign]\nname = 'x'\nrepeats = 2\n", "campaign.repeats: unknown key"),
    ("[campaign]\nname = 'x'\nrepetitions = 0\n", "campaign.repetitions: must be >= 1"),
    ("[campaign]\nname = 'x'\n[axes]\ncontroller = ['pid']\n", "axes.controller[0]: 'pid' is not"),
    ("[campaign]\nname = 'x'\n[axes]\ncontroller = []\n", "axes.controller: expected a non-empty"),
    (
        "[campaign]\nname = 'x'\n[axes]\n'plant.payload_mas' = [1.0]\n",
        "axes.plant.payload_mas[0]: sim.toml has no key plant.payload_mas",
    ),
    (
        "[campaign]\nname = 'x'\n[axes]\n'plant.quad_mass' = [[1.0]]\n",
        "axes.plant.quad_mass[0]: expected 2 elements, got 1",
    ),
    (
        "[campaign]\nname = 'x'\n[axes]\n'controller.toml:horizon' = [8.5]\n",
        "axes.controller.toml:horizon[0]: expected an integer",
    ),
    (
        "[campaign]\nname = 'x'\n[axes]\n'nope.toml:a' = [1]\n",
        "axes.nope.toml:a[0]: no nope.toml in",
    ),
    ("[campaign]\nname = 'x'\n[axes]\nwind = [1]\n", "axes.wind[0]: unknown key"),
    ("[campaign]\nname = 'x'\n[fixed]\npreset = 'fast'\n", "fixed.preset: 'fast' is not a"),
    ("[campaign]\nname = 'x'\n[fixed]\nseed = -1\n", "fixed.seed: expected an integer >= 0"),
    ("[campaign]\nname = 'x'\n[fixed]\ntrajectory = 'loop'\n", "fixed.trajectory: unknown"),
    (
        "[campaign]\nname = 'x'\n[trajectories.s]\nkind = 'spiral'\nperiod = -2\n",
        "trajectories.s.period: must be positive",
    ),
    (
        "[campaign]\nname = 'x'\n[trajectories.s]\nkind = 'spiral'\nsize = 2\n",
        "trajectories.s.size: unknown parameter of a spiral",
    ),
    ("[campaign]\nname = 'x'\n[trajectories.s]\nkind = 'loop'\n", "trajectories.s.kind: 'loop'"),
    ("[campaign]\nname = 'x'\n[axes]\nseed = [1]\n", "trajectory: every case needs one"),
    (
        "[campaign]\nname = 'x'\n[axes]\nseed = [1]\n[fixed]\nseed = 2\ntrajectory = 'spiral'\n",
        "fixed.seed: also an axis",
    ),
    (
        "[campaign]\nname = 'x'\n[axes]\nseed = [1]\n[[cases]]\nseed = 1\n",
        "cases[0].seed: also an axis",
    ),
    ("[campaign]\nname = 'x'\n[[cases]]\nlabel = 3\n", "cases[0].label: expected a non-empty"),
    (
        "[campaign]\nname = 'x'\n[[cases]]\nseed = 1\ntrajectory = 'spiral'\n"
        "[[cases]]\nseed = 1\ntrajectory = 'spiral'\n",
        "cases: case 1 repeats case 0",
    ),
    (
        "[campaign]\nname = 'x'\n[axes]\nseed = [1]\n'disturbances.gust_seed' = [3]\n"
        "[fixed]\ntrajectory = 'spiral'\n",
        "axes.disturbances.gust_seed: set by seed",
    ),
    ("[campaign\nname = 'x'\n", "invalid TOML"),
]


@pytest.mark.parametrize("text,expected", BAD, ids=[e for _, e in BAD])
def test_bad_campaign_files_name_file_and_key(tmp_path, text, expected):
    path = write(tmp_path, text, "bad.toml")
    with pytest.raises(CampaignError) as err:
        load_campaign(path, CONFIG)
    assert str(err.value).startswith(f"{path}: ")
    assert expected in str(err.value)


def _row(case_id, index, ctrl, mass, result, rmse, **extra):
    return {
        "case_id": case_id,
        "campaign": "t",
        "index": index,
        "axis.controller": ctrl,
        "axis.plant.payload_mass": mass,
        "result": result,
        "rmse_clipped_m": rmse,
        **extra,
    }


ROWS = [
    _row("a", 0, "mpc", 0.9, "completed", 0.01),
    _row("b", 1, "mpc", 1.1, "degraded", 0.03),
    _row("c", 2, "lqr", 0.9, "diverged", 5.0, reason="tilt 81 deg"),
    _row("d", 3, "lqr", 1.1, "error", None, reason="stack failed to start: sim exited"),
]


def test_results_table_round_trips_and_resumes_all_but_error_rows(tmp_path):
    table = ResultsTable(tmp_path)
    for row in ROWS:
        table.put(row)
    table.save()
    again = ResultsTable(tmp_path)
    assert [r["case_id"] for r in again.ordered()] == ["a", "b", "c", "d"]
    assert again.rows["c"]["reason"] == "tilt 81 deg" and again.rows["a"]["rmse_clipped_m"] == 0.01
    assert [again.finished(k) for k in "abcde"] == [True, True, True, False, False]
    csv_lines = (tmp_path / "results.csv").read_text().splitlines()
    assert len(csv_lines) == 5 and csv_lines[0].startswith("case_id,campaign,index,axis.")


def test_report_counts_successes_per_axis_and_draws_the_figures(tmp_path):
    # the flights' safety set (flattened summary columns), b broke the tension limit
    safety = (("a", 1.40, 1.30, 10.1), ("b", 1.20, 0.10, 19.5))
    rows = [dict(r) for r in ROWS]
    for r, (_, sep, tension, tilt) in zip(rows, safety, strict=False):
        r.update(safety_min_quad_separation_m=sep, safety_min_cable_tension_n=tension,
                 safety_max_tilt_deg=tilt)  # fmt: skip
    rows[1].update(broke="tension", limit="safety.min_cable_tension_n 0.1 N < 0.2 N")
    path = write_report(rows, ("controller", "plant.payload_mass"), "t", tmp_path)
    text = path.read_text()
    # mpc: a completed, b degraded -> 1 of 2; RMSE over the flights that flew to the end (a
    # and b: a degraded flight did); the safety set's worst case over both
    assert (
        "| mpc | 2 | 1 | 50% | 0.0120 | 0.0200 | 0.0280 | 0.0300 | 1.200 | 0.100 | 19.5 |" in text
    )
    assert "| lqr | 2 | 0 | 0% | n/a | n/a | n/a | n/a | n/a | n/a | n/a |" in text
    assert " (tension) | safety.min_cable_tension_n 0.1 N < 0.2 N |" in text
    assert "| 0.9 | 2 | 1 | 50% | 0.0100 |" in text
    assert "`d` | controller=lqr, plant.payload_mass=1.1 | error | stack failed" in text
    for name in (
        "rmse_controller",
        "success_controller",
        "rmse_plant_payload_mass",
        "success_plant_payload_mass",
        "heatmap",
    ):
        png = tmp_path / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"({name}.png)" in text


def test_listed_cases_times_axes_with_labels(tmp_path):
    text = """
[campaign]
name = "m"
[axes]
trajectory = ["spiral", "figure8"]
[[cases]]
label = "nominal"
[[cases]]
label = "wind 1 N"
"disturbances.wind_force_payload_n" = [1.0, 0.0, 0.0]
[[cases]]
label = "gusts"
"disturbances.gust_force_std_n" = 0.2
seed = 3
"""
    c = load_campaign(write(tmp_path, text), CONFIG)
    assert c.axis_names == (
        "label",
        "disturbances.wind_force_payload_n",
        "disturbances.gust_force_std_n",
        "seed",
        "trajectory",
    )
    assert [(k.axes["label"], k.axes["trajectory"]) for k in c.cases] == [
        (lab, t) for lab in ("nominal", "wind 1 N", "gusts") for t in ("spiral", "figure8")
    ]
    nominal, wind = c.cases[0], c.cases[2]
    assert nominal.spec["overrides"] == {} and "label" not in json.dumps(nominal.spec)
    assert wind.spec["overrides"] == {
        "sim.toml": {"disturbances.wind_force_payload_n": [1.0, 0.0, 0.0]}
    }
    assert "disturbances.wind_force_payload_n" not in nominal.axes  # the base value


def test_an_out_dir_that_cannot_be_written_is_a_usage_error_before_anything_flies(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    out = subprocess.run(
        [str(BIN / "tandem-gcs"), "campaign", str(ROOT / "campaigns" / "smoke.toml"),
         "--out", str(blocker / "results")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 2, out.stderr
    assert f"--out {blocker / 'results'}: cannot write there" in out.stderr
    assert "Traceback" not in out.stderr and "to fly" not in out.stderr
