"""One campaign case, end to end, on the machine that runs it: a private config directory on free
loopback ports, a stack (tandem-sim, tandem-fc, the recorder, started by their console
scripts), one flight through the ground's flight library, one results row.

:func:`run_case` is what a local process pool or a Dask worker executes: it takes a plain
:class:`CaseTask` and returns a plain dict, and never raises for what a flight or a stack
does. A case whose stack does not come up, whose flight is refused or times out, is a row
with ``result = "error"`` and the reason; a diverged flight is the flight library's row.

Stacks (the row's ``stack`` column): ``fresh``, started for the case and stopped after it, or
``warm`` (``CaseTask.warm``): the worker process keeps one stack (:class:`WarmStack`) and
flies case after case on it. Before each case but its first, the last flight's file is
collected, the case's files that a running stack can take (:data:`WARM_FILES`) are written into
the stack's config directory, the fc is reset (MAV_CMD_TANDEM_RESET), then the simulator and
the fc are told MAV_CMD_TANDEM_LOAD_CASE: each reads them again and starts over as a freshly
started node would. A case that differs in any other file (vehicle, timing, bus, recorder...)
gets a new stack; a case the warm stack cannot load or fly (a config a node refuses, a stack
that died) is flown on a fresh stack, so its row is the one a fresh stack gives; a case the
flight library refuses (a bad trajectory, a refused mission) is the same error row either way,
and the warm stack flies on. The campaign stops each worker's stack at its end
(:func:`retire_warm_stack`).
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import shutil
import socket
import sys
import tempfile
import time
import tomllib
import traceback
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from ground import launcher
from ground.campaign import flight as fl
from ground.campaign.config import dump_toml, write_config_texts
from ground.flight import Refused, UsageError
from ground.flight_result import Result
from ground.stack import NodeExited, NodeSilent, wait_heard
from ground.trajectory_spec import TrajectorySpec
from messages.config import ensure_local_keyring
from messages.dialect import mavlink as mav

# The case's own bus, config and key ring: nothing from the caller's environment.
CASE_ENV = (
    "TANDEM_BUS_LISTEN",
    "TANDEM_BUS_CONNECT",
    "TANDEM_CONFIG_DIR",
    "TANDEM_KEYRING",
    "TANDEM_SECURITY_STATE",
    # a Dask worker's nanny sets these to 1; the BLAS's thread count changes the design's
    # last bits (the discrete model's expm already), so a case flies as a local job's does
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
)
PORT_CLASH = "Address already in use"
LOG_TAIL_LINES = 6
# The files a warm stack takes between cases (MAV_CMD_TANDEM_LOAD_CASE: the simulator re-reads
# sim.toml, the fc builds itself again from controller.toml, fc.toml, reach.toml, bounds via
# controller.toml's loader; the ground reads reach.toml and limits.toml per flight). Every
# other file is the stack's for its life.
WARM_FILES = frozenset({"sim.toml", "controller.toml", "fc.toml", "reach.toml", "limits.toml"})
LOAD_TIMEOUT_S = 60.0  # for a node to build the case (MPC set-up, kernels already compiled)
RECORDED_TIMEOUT_S = 30.0  # for the recorder to close a flight's file after the flight
WARM_TAIL_S = 0.25  # a warm stack's recorder.toml flight_tail_s (at most), s
WARM_BATCH_S = 0.1  # a warm stack's recorder.toml batch_s (at most), s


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
    warm: bool = False  # fly on this worker's warm stack when it can take the case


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
    summary, reason, note = None, None, None
    stack = "warm" if task.warm else "fresh"
    try:
        if task.warm:
            summary, note = _fly_warm(task, work, recordings)
        if summary is None:
            stack = "fresh"
            summary = _fly_in_fresh_stack(task, work, recordings)
        summary["stack"] = stack
    except StackFailed as exc:
        reason = f"stack failed to start: {exc}"
    except Exception as exc:  # a flight that cannot run is a row, never a crash
        reason = f"{type(exc).__name__}: {exc}".strip()
        (work / "logs").mkdir(parents=True, exist_ok=True)
        (work / "logs" / "campaign.log").write_text(traceback.format_exc())
    recording = None
    if summary is not None:
        row.update(summary)
        recording = summary["recording"]
    else:
        row.update({"result": Result.ERROR.value, "reason": reason, "stack": stack})
    row.update(
        {
            "recording": recording,
            "case_wall_s": time.monotonic() - t0,
            "stack_note": note,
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


class WarmStack:
    """A stack this worker process keeps between cases: started on the first case's config in
    a temporary directory, its recorder rotating files per flight (each moved to the case's
    ``<case_id>.rrd``). ``key``: the config files it cannot change (:func:`stack_key`)."""

    def __init__(self, task: CaseTask):
        self.key = stack_key(task.config_texts)
        self.root = Path(tempfile.mkdtemp(prefix="tandem-warm-"))
        self.logs = self.root / "logs"
        self.loaded = True  # the nodes run the config they started with (the first case's)
        self.pending: list[tuple[str, Path]] = []  # (the recorder's file, its case's name)
        self.recorded: set[str] = set()  # files the recorder said it finished, not yet moved
        for attempt in (1, 2):  # free ports are picked, then bound: another stack may win
            self.config = write_config_texts(warm_texts(task.config_texts), self.root / "config")
            ensure_local_keyring(self.config, env={})
            self.stack = launcher.Stack(self.logs)
            _start(self.stack, self.config, self.root / "recordings", None)
            self.session = fl.open_session(self.config)  # for the stack's life
            self.closed = fl.recorded_files(self.session)
            try:
                self.up_s = _wait_heard(self.stack, self.session, self.logs, task.start_timeout_s)
                return
            except StackFailed as exc:
                self.session.close()
                self.stack.stop(timeout_s=20.0)
                if attempt == 1 and PORT_CLASH in str(exc):
                    shutil.rmtree(self.logs, ignore_errors=True)
                    continue
                shutil.rmtree(self.root, ignore_errors=True)
                raise
        raise AssertionError("unreachable")

    def fly(self, task: CaseTask, recordings: Path, log: Path) -> dict | str:
        """The case's flight summary as a row (:meth:`FlightSummary.to_row` and the stack's
        columns), or why this stack could not take the case (a node refused its config or
        did not answer: the caller flies it on a fresh stack)."""
        t0 = time.monotonic()
        self.collect(wait=False)  # the files the recorder finished meanwhile (the last
        # flight's closes at this case's RESET at the latest and is merged in the background)
        for name in WARM_FILES & task.config_texts.keys():
            (self.config / name).write_text(task.config_texts[name])
        first, session = self.loaded, self.session
        _wait_heard(self.stack, session, self.logs, task.start_timeout_s)
        if not first:
            why = self._load(session)
            if why is not None:
                return why
        self.loaded = False
        reset_s = time.monotonic() - t0
        with log.open("a") as fh:
            flown = fl.fly_case(
                session, self.config, task.spec, task.wall_timeout_s,
                lambda text: print(text, file=fh),
            )  # fmt: skip
        summary = flown.to_row()
        path = flown.recording
        if path:  # moved once the recorder finished it: now (shipped), or later (at the
            # latest when the stack retires, at the campaign's end)
            dest = recordings / f"{task.case_id}.rrd"
            self.pending.append((path, dest))
            summary["recording"] = str(dest)
            if task.ship_recording:
                fl.reset_fc(session)  # the file closes at the reset (the recorder's rule)
                self.collect(wait=True)
        summary["stack"] = "warm"
        summary["stack_up_s"] = self.up_s if first else 0.0
        summary["reset_s"] = reset_s
        return summary

    def _load(self, session) -> str | None:
        """The case written into the config directory, loaded: the fc disarmed and its mission
        dropped (RESET: it commands nothing any more), the simulator parked on the case's
        sim.toml, then the fc built for the case, so that it only ever sees the case's parked
        states, as a fresh fc does. None, or why the stack could not take the case."""
        if not fl.reset_fc(session):
            return "tandem-fc did not accept the reset"
        for node in ("sim", "fc"):  # the fc built on the parked simulator only
            if node == "fc":
                fl.forget_vehicle(session)
            result, texts = fl.load_case(session, node, LOAD_TIMEOUT_S)
            if result != mav.MAV_RESULT_ACCEPTED:
                return f"tandem-{node} did not load the case ({result}): {texts}"
        if not fl.wait_parked(session, LOAD_TIMEOUT_S):
            return "no parked state and disarmed fc heard after the load"
        return None

    def collect(self, wait: bool) -> None:
        """Move each flight file the recorder has finished (``RECORDED``) to its case's
        ``<case_id>.rrd`` (as a fresh stack's recorder names it); ``wait``: every pending
        one, StackFailed after :data:`RECORDED_TIMEOUT_S`."""
        deadline = time.monotonic() + RECORDED_TIMEOUT_S
        while True:
            with contextlib.suppress(queue.Empty):
                while True:
                    self.recorded.add(self.closed.get_nowait())
            for item in [p for p in self.pending if p[0] in self.recorded]:
                path, dest = item
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.move(path, dest)
                self.pending.remove(item)
                self.recorded.discard(path)
            if not wait or not self.pending:
                return
            if (left := deadline - time.monotonic()) <= 0:
                missing = ", ".join(p for p, _ in self.pending)
                raise StackFailed(
                    f"the recorder did not finish {missing} within {RECORDED_TIMEOUT_S:g} s"
                )
            with contextlib.suppress(queue.Empty):
                self.recorded.add(self.closed.get(timeout=left))

    def close(self) -> None:
        """Move the flights' files (the last one closes at a reset), stop the stack, move any
        file still pending (its recorder has stopped: it closed the file, or was killed and
        left what it wrote) and remove the stack's directory; a file the rows name that is
        not there is said on stderr, and the directory is kept."""
        with contextlib.suppress(StackFailed):
            if self.pending:
                fl.reset_fc(self.session)
            self.collect(wait=True)
        self.session.close()
        self.stack.stop(timeout_s=20.0)
        for path, dest in list(self.pending):
            if Path(path).exists():
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.move(path, dest)
                self.pending.remove((path, dest))
        if self.pending:
            missing = ", ".join(str(dest) for _, dest in self.pending)
            print(
                f"campaign: no recording for {missing} (stack kept: {self.root})", file=sys.stderr
            )
            return
        shutil.rmtree(self.root, ignore_errors=True)


def warm_texts(texts: dict[str, str]) -> dict[str, str]:
    """A warm stack's own config: the first case's, its recorder closing a flight's file
    :data:`WARM_TAIL_S` after the mission ends (a fresh stack's recorder is stopped about as
    soon) and answering within :data:`WARM_BATCH_S` (its writer's batch window: the ground
    waits for it to name the flight's file), each at most the case's value."""
    data = tomllib.loads(texts["recorder.toml"])
    for key, most in (("flight_tail_s", WARM_TAIL_S), ("batch_s", WARM_BATCH_S)):
        data[key] = min(data.get(key, most), most)
    return {**texts, "recorder.toml": dump_toml(data)}


def stack_key(texts: dict[str, str]) -> tuple:
    """What a warm stack's config must equal for it to take a case: every file but
    :data:`WARM_FILES` (bus.toml as in the task: ports are the worker's)."""
    return tuple(sorted((n, t) for n, t in texts.items() if n not in WARM_FILES))


_warm: list[WarmStack] = []  # this worker process's warm stack (at most one)


def _fly_warm(task: CaseTask, work: Path, recordings: Path) -> tuple[dict | None, str | None]:
    """The case on this process's warm stack (started or replaced as its config needs), and
    a note: why a new stack was started, or (with no summary) why the case goes to a fresh
    stack (the warm one could not start, load or fly it)."""
    note = None
    if _warm and _warm[0].key != stack_key(task.config_texts):
        retire_warm_stack()
        note = "new warm stack: the case changes files a running stack keeps"
    if not _warm:
        try:
            _warm.append(WarmStack(task))
        except StackFailed as exc:
            return None, f"warm stack did not start: {exc}"
    (work / "logs").mkdir(parents=True, exist_ok=True)
    try:
        with _quiet(work / "logs" / "ground.log"):
            summary = _warm[0].fly(task, recordings, work / "logs" / "ground.log")
    except (UsageError, Refused):  # the case's own (a fresh stack says the same): the row's
        raise
    except Exception as exc:  # a stack that failed a flight is not trusted with the next
        retire_warm_stack()
        return None, f"warm flight failed: {type(exc).__name__}: {exc}"
    if isinstance(summary, str):
        return None, summary
    return summary, note


def retire_warm_stack() -> None:
    """Stop this process's warm stack, if it has one: the campaign calls it on every worker
    at its end (a process cannot exit while the stack's bus session runs, so atexit is too
    late)."""
    while _warm:
        _warm.pop().close()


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


def _start(stack: launcher.Stack, config: Path, recordings: Path, name: str | None) -> None:
    """The three nodes; the recorder writes ``<recordings>/<name>.rrd`` (None: a file per
    flight, a warm stack's)."""
    common = ["--config", str(config)]
    stack.start("sim", "tandem-sim", common, loop=True)
    stack.start("fc", "tandem-fc", ["run", *common], loop=True)
    named = [] if name is None else ["--name", name]
    stack.start("recorder", "tandem-recorder", [*common, "--out", str(recordings), *named])


def _wait_heard(stack: launcher.Stack, session, logs: Path, timeout_s: float) -> float:
    """Wait for every node's heartbeat on ``session`` (:func:`ground.stack.wait_heard`); the
    seconds it took. StackFailed naming the node that exited or stayed silent."""
    try:
        return wait_heard(stack, lambda node: fl.alive(session, node), timeout_s)
    except NodeExited as exc:
        tail = _log_tail(logs / f"{exc.name}.log")
        raise StackFailed(f"tandem-{exc.name} exited with code {exc.code}: {tail}") from None
    except NodeSilent as exc:
        tail = _log_tail(logs / f"{exc.name}.log")
        raise StackFailed(f"tandem-{exc.name} not heard within {timeout_s:g} s: {tail}") from None


def _wait_and_fly(task: CaseTask, stack: launcher.Stack, config: Path, logs: Path) -> dict:
    with fl.open_session(config) as session:
        up_s = _wait_heard(stack, session, logs, task.start_timeout_s)
        with (logs / "ground.log").open("a") as log:
            summary = fl.fly_case(
                session, config, task.spec, task.wall_timeout_s, lambda text: print(text, file=log)
            ).to_row()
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


def _cell(value):
    if isinstance(value, list | tuple | dict):
        return json.dumps(value)
    return value


def fly_args(spec: dict) -> list[str] | None:
    """The ``tandem-gcs fly`` arguments that fly this case's trajectory by hand (None for a
    hover, which ``fly`` has no subcommand for)."""
    return TrajectorySpec.from_dict(spec["trajectory"]).to_args()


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
