"""One campaign case, end to end, on the machine that runs it: a private config directory on free
loopback ports, a fresh stack (tandem-sim, tandem-fc, the recorder, started by their console
scripts), one flight through the ground's flight library, the stack stopped, one results row.

:func:`run_case` is what a local process pool or a Dask worker executes: it takes a plain
:class:`CaseTask` and returns a plain dict, and never raises for what a flight or a stack
does. A case whose stack does not come up, whose flight is refused or times out, is a row
with ``result = "error"`` and the reason; a diverged flight is the flight library's row.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import socket
import tempfile
import time
import traceback
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from ground import campaign_flight as fl
from ground import launcher
from ground.campaign_config import write_config_texts
from messages.config import ensure_local_keyring

NODES = ("sim", "fc", "recorder")
# The case's own bus, config and key ring: nothing from the caller's environment.
CASE_ENV = (
    "TANDEM_BUS_LISTEN",
    "TANDEM_BUS_CONNECT",
    "TANDEM_CONFIG_DIR",
    "TANDEM_KEYRING",
    "TANDEM_SECURITY_STATE",
)
PORT_CLASH = "Address already in use"
LOG_TAIL_LINES = 6


@dataclass(frozen=True)
class CaseTask:
    """Everything a worker needs to fly one case, nothing it must find on its own disk.

    ``config_texts``: the case's config files (``{name: text}``), bus ports reassigned on the
    worker; ``work_dir``: where the case's config and node logs go (``<work_dir>/<case_id>/``);
    ``recordings_dir``: where the recorder writes ``<case_id>.rrd``; empty strings: a temporary
    directory on the worker; ``ship_recording``: return the recording's bytes and delete the
    work files (workers without a shared store).
    """

    case_id: str
    index: int
    campaign: str
    axes: dict
    spec: dict
    config_texts: dict
    work_dir: str
    recordings_dir: str
    start_timeout_s: float
    wall_timeout_s: float
    ship_recording: bool = False


class StackFailed(Exception):
    """The case's stack did not come up; the message says which node and why."""


def run_case(task: CaseTask) -> dict:
    """Fly ``task``'s case in a fresh stack; ``{"row": dict, "recording_bytes": bytes|None}``."""
    started = datetime.now(UTC).isoformat(timespec="seconds")
    t0 = time.monotonic()
    root = Path(task.work_dir or tempfile.mkdtemp(prefix="tandem-campaign-"))
    work = root / task.case_id
    recordings = Path(task.recordings_dir) if task.recordings_dir else root / "recordings"
    row = {
        "case_id": task.case_id,
        "campaign": task.campaign,
        "index": task.index,
        **{f"axis.{k}": _cell(v) for k, v in task.axes.items()},
    }
    for key in CASE_ENV:  # the case's nodes and ground talk only to each other
        os.environ.pop(key, None)
    summary, reason = None, None
    try:
        summary = _fly_in_fresh_stack(task, work, recordings)
    except StackFailed as exc:
        reason = f"stack failed to start: {exc}"
    except Exception as exc:  # a flight that cannot run is a row, never a crash
        reason = f"{type(exc).__name__}: {exc}".strip()
        (work / "logs").mkdir(parents=True, exist_ok=True)
        (work / "logs" / "campaign.log").write_text(traceback.format_exc())
    recording = None
    if summary is not None:
        row.update(flatten_summary(summary))
        recording = summary.get("recording")
    else:
        row.update({"result": "error", "reason": reason})
    row.update(
        {
            "recording": recording,
            "case_wall_s": time.monotonic() - t0,
            "started_utc": started,
            "host": socket.gethostname(),
            "seed": task.spec.get("seed"),
            "fly_args": json.dumps(fly_args(task.spec)),
            "case_json": json.dumps(task.spec, sort_keys=True),
            "config_json": json.dumps(task.config_texts, sort_keys=True),
        }
    )
    data = None
    if task.ship_recording:
        if recording and Path(recording).is_file():
            data = Path(recording).read_bytes()
            Path(recording).unlink()
        shutil.rmtree(work if task.work_dir else root, ignore_errors=True)
    return {"row": row, "recording_bytes": data}


def _fly_in_fresh_stack(task: CaseTask, work: Path, recordings: Path) -> dict:
    if work.exists():
        shutil.rmtree(work)
    for attempt in (1, 2):  # free ports are picked, then bound: another stack may win the race
        config = write_config_texts(task.config_texts, work / "config")
        ensure_local_keyring(config, env={})  # with security on: the case's own keys
        logs = work / "logs"
        try:
            with launcher.Stack(logs) as stack:
                _start(stack, config, recordings, task.case_id)
                with _quiet(logs / "ground.log"):
                    return _wait_and_fly(task, stack, config, logs)
        except StackFailed as exc:
            if attempt == 1 and PORT_CLASH in str(exc):
                shutil.rmtree(logs, ignore_errors=True)
                continue
            raise
    raise AssertionError("unreachable")


def _start(stack: launcher.Stack, config: Path, recordings: Path, name: str) -> None:
    common = ["--config", str(config)]
    stack.start("sim", "tandem-sim", common)
    stack.start("fc", "tandem-fc", ["run", *common])
    stack.start(
        "recorder", "tandem-gcs", ["record", *common, "--out", str(recordings), "--name", name]
    )


def _wait_and_fly(task: CaseTask, stack: launcher.Stack, config: Path, logs: Path) -> dict:
    t0 = time.monotonic()
    with fl.open_session(config) as session:
        deadline = time.monotonic() + task.start_timeout_s
        for node in NODES:
            while not fl.alive(session, node):
                dead = stack.dead()
                if dead:
                    name, code = next(iter(dead.items()))
                    raise StackFailed(
                        f"tandem-{name} exited with code {code}: {_log_tail(logs / f'{name}.log')}"
                    )
                if time.monotonic() > deadline:
                    raise StackFailed(
                        f"tandem-{node} not heard within {task.start_timeout_s:g} s: "
                        f"{_log_tail(logs / f'{node}.log')}"
                    )
                time.sleep(0.05)
        up_s = time.monotonic() - t0
        with (logs / "ground.log").open("a") as log:
            summary = fl.fly_case(
                session, config, task.spec, task.wall_timeout_s, lambda text: print(text, file=log)
            )
    t_stop = time.monotonic()
    summary["node_exit_codes"] = json.dumps(stack.stop(timeout_s=20.0))
    summary["stack_up_s"] = up_s  # wall time from the nodes' start to every heartbeat
    summary["stack_stop_s"] = time.monotonic() - t_stop
    return summary


def _log_tail(path: Path) -> str:
    try:
        lines = [ln.strip() for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return "(no log)"
    return " | ".join(lines[-LOG_TAIL_LINES:]) or "(empty log)"


@contextlib.contextmanager
def _quiet(path: Path):
    """What the case's ground session prints (bus warnings) goes to the case's log, not the
    campaign's stderr (process-wide: one case per worker process or thread at a time)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as fh, contextlib.redirect_stderr(fh):
        yield


def flatten_summary(summary: dict) -> dict:
    """A flight summary as flat columns: nested dicts joined with '_', lists as JSON."""
    out = {}
    for key, value in summary.items():
        if isinstance(value, dict):
            for sub, v in flatten_summary(value).items():
                out[f"{key}_{sub}"] = v
        else:
            out[key] = _cell(value)
    return out


def _cell(value):
    if isinstance(value, list | tuple | dict):
        return json.dumps(value)
    return value


def fly_args(spec: dict) -> list[str] | None:
    """The ``tandem-gcs fly`` arguments that fly this case's trajectory by hand (None for a
    hover, which ``fly`` has no subcommand for)."""
    t = spec["trajectory"]
    kind = t["kind"]
    if kind == "hover":
        return None
    names = {
        "spiral": ("radius", "period", "climb", "duration"),
        "figure8": ("size", "period", "duration"),
        "line": ("speed",),
    }[kind]
    args = ["fly", kind]
    if kind == "line":
        args += [repr(t["x"]), repr(t["y"]), repr(t["z"])]
    for name in names:
        args += [f"--{name}", repr(t[name])]
    if kind != "line":
        args += ["--no-blend"] if t["blend"] == 0 else ["--blend", repr(t["blend"])]
    return args


def rerun_task(
    row: dict, work_dir: str, recordings_dir: str, timeout_s: tuple[float, float] = (60.0, 300.0)
) -> CaseTask:
    """The task that re-flies a results row from the row alone (its spec and its config)."""
    axes = {k[len("axis.") :]: v for k, v in row.items() if k.startswith("axis.")}
    return CaseTask(
        case_id=row["case_id"],
        index=int(row["index"]),
        campaign=row["campaign"],
        axes=axes,
        spec=json.loads(row["case_json"]),
        config_texts=json.loads(row["config_json"]),
        work_dir=work_dir,
        recordings_dir=recordings_dir,
        start_timeout_s=timeout_s[0],
        wall_timeout_s=timeout_s[1],
    )
