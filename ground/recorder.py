"""The telemetry recorder node (``tandem-gcs record``): every tandem message into Rerun.

Files, one per flight: the ground announces each flight with a STATUSTEXT
``FLIGHT <trajectory> <controller> <duration_s> <blend_s>``
before starting it (:mod:`ground.announce`). The recorder then closes its current file, opens
``<out>/<UTC timestamp>-<trajectory>-<controller>.rrd`` and answers with a STATUSTEXT
``RECORDING <path>`` (the ``recording`` field of ``fly``'s summary). Messages heard before
the first announcement are held and go into the first flight's file (or into
``<timestamp>-idle.rrd`` at exit if no flight came); messages after a flight stay in its
file until the next announcement. ``--name NAME``: one file ``<out>/NAME.rrd``, no rotation.

Every message is logged raw under ``bus/<sysid>/<compid>/<NAME>`` (AnyValues, one row per
message; timeline ``msg_seq`` = arrival order, ``sim_time`` = simulator time, ``wall_time``):
that is what ``report`` reads back. Views for people: ``world/...`` (3D scene), ``plots/...``
(time series), ``log`` (text). Static data under ``static/``. Count in = count logged is
reported at exit (log line on stderr and a STATUSTEXT).
"""

from __future__ import annotations

import dataclasses
import logging
import queue
import signal
import sys
import threading
import time
import uuid
from collections import deque
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import rerun as rr

from common.bounds import StateBounds
from common.config import load_config, param
from common.vehicle import VehicleParams
from ground.announce import parse_announcement, recording_text
from ground.blueprint import default_blueprint
from messages import keys
from messages.dialect import mavlink as mav
from messages.mission import decode_waypoint
from messages.state import cable_angles, euler_zyx, sim_state_arrays
from messages.statustext import StatustextAssembler, statustext_messages

LOG = logging.getLogger("tandem.recorder")
APP_ID = "tandem"
IDLE_BUFFER_MAX = 100_000  # messages held before the first announcement, then an idle file
TAUT_COLOR, SLACK_COLOR = (40, 200, 80), (230, 50, 50)
SEVERITY_LEVELS = {0: "CRITICAL", 1: "CRITICAL", 2: "CRITICAL", 3: "ERROR", 4: "WARN"}
MODE_NAMES = {0: "STANDBY", 1: "HOLD", 2: "MISSION", 3: "GOTO"}
CONTROLLER_NAMES = {mav.TANDEM_CONTROLLER_MPC: "mpc", mav.TANDEM_CONTROLLER_LQR: "lqr"}
SIM_STATUS_NAMES = {0: "WAITING", 1: "RUNNING", 2: "PAUSED", 3: "DIVERGED"}


@dataclass(frozen=True)
class RecorderConfig:
    """``config/recorder.toml``."""

    out_dir: str = param(doc="default output directory (relative to the working directory)")
    trail_points: int = param(units="points", ge=2, doc="payload trail length in the 3D scene")
    thrust_arrow_m_per_n: float = param(units="m/N", gt=0, doc="thrust arrow length per newton")
    quad_box_height_m: float = param(units="m", gt=0, doc="height of each quad's box")
    heartbeat_rate_hz: float = param(units="Hz", gt=0, doc="recorder HEARTBEAT rate")


def load_recorder_config(config_dir: str | Path) -> RecorderConfig:
    return load_config(Path(config_dir) / "recorder.toml", RecorderConfig)


def raw_entity(sysid: int, compid: int, name: str) -> str:
    """Entity path of the raw rows of message ``name`` from sender (sysid, compid)."""
    return f"bus/{sysid}/{compid}/{name}"


def _raw_values(msg) -> dict:
    """AnyValues of a message: ``<NAME>.<field>`` (a component name has one type per recording)."""
    out = {}
    prefix = msg.get_type()
    for name in msg.get_fieldnames():
        value = getattr(msg, name)
        if isinstance(value, bytes):
            value = value.split(b"\0", 1)[0].decode("utf-8", "replace")
        elif isinstance(value, list | tuple):
            value = np.asarray(value, dtype=np.float64 if isinstance(value[0], float) else np.int64)
        elif isinstance(value, float):
            value = np.float64(value)
        elif isinstance(value, int):
            value = np.int64(value)
        out[f"{prefix}.{name}"] = value
    return out


def _prefixed(prefix: str, values: dict) -> dict:
    return {f"{prefix}.{k}": v for k, v in values.items()}


# ---------------------------------------------------------------------------- the log
class FlightLog:
    """One Rerun recording (file and/or viewer) and the mapping of messages onto entities."""

    def __init__(self, path: Path | None, connect_url: str | None, static: dict, cfg):
        self.path = path
        self.cfg = cfg
        self.vehicle: VehicleParams = static["vehicle"]
        self.bounds: StateBounds = static["bounds"]
        self.rec = rr.RecordingStream(APP_ID, recording_id=str(uuid.uuid4()))
        sinks = []
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(path)))
        if connect_url:
            sinks.append(rr.GrpcSink(connect_url))
        self.rec.set_sinks(*sinks, default_blueprint=default_blueprint())
        if path is not None:
            self.rec.send_recording_name(path.stem)
        self._trail: deque = deque(maxlen=cfg.trail_points)
        self._mode = self._sim_status = self._controller = None
        self._mission_count = 0
        self._mission: dict[int, np.ndarray] = {}
        self._log_static(static)

    def _log_static(self, static: dict) -> None:
        rec, v, b = self.rec, self.vehicle, self.bounds
        rec.log(
            "static/vehicle",
            rr.AnyValues(**_prefixed("vehicle", dataclasses.asdict(v))),
            static=True,
        )
        rec.log(
            "static/bounds", rr.AnyValues(**_prefixed("bounds", dataclasses.asdict(b))), static=True
        )
        for name, text in static["config_files"].items():
            rec.log(f"static/config/{name}", rr.TextDocument(text), static=True)
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        half = (v.arm_length, v.arm_length, self.cfg.quad_box_height_m / 2)
        for i, color in ((1, (60, 120, 230)), (2, (230, 140, 40))):
            rec.log(
                f"world/quad{i}/body",
                rr.Boxes3D(half_sizes=[half], colors=[color], fill_mode="solid"),
                static=True,
            )
        rotors = [f"q{q} rotor {r}" for q in (1, 2) for r in range(1, 5)]
        for q in (1, 2):
            rec.log(
                f"plots/rotors/quad{q}",
                rr.SeriesLines(names=rotors[4 * q - 4 : 4 * q]),
                static=True,
            )
        limits = rr.SeriesLines(names=["min", "max"], colors=[(200, 0, 0), (200, 0, 0)])
        for path in ("plots/rotors/quad1_limits", "plots/rotors/quad2_limits"):
            rec.log(path, limits, static=True)
        rec.log("plots/alpha/bounds", limits, static=True)
        rec.log(
            "plots/beta/bounds", rr.SeriesLines(names=["-max", "-min", "min", "max"]), static=True
        )
        rec.log("plots/alpha/cables", rr.SeriesLines(names=["alpha 1", "alpha 2"]), static=True)
        rec.log("plots/beta/cables", rr.SeriesLines(names=["beta 1", "beta 2"]), static=True)
        rec.log("plots/tension", rr.SeriesLines(names=["cable 1", "cable 2"]), static=True)
        for q in (1, 2):
            rec.log(
                f"plots/euler/quad{q}", rr.SeriesLines(names=["phi", "theta", "psi"]), static=True
            )
        rec.log(
            "plots/payload/x/bound",
            rr.SeriesLines(names=["x min"], colors=[(200, 0, 0)]),
            static=True,
        )

    # -------------------------------------------------------------- per message
    def log(self, msg, seq: int, wall_s: float) -> None:
        rec = self.rec
        name = msg.get_type()
        rec.set_time("msg_seq", sequence=seq)
        rec.set_time("wall_time", timestamp=wall_s)
        if hasattr(msg, "time_usec") and name != "HEARTBEAT":
            rec.set_time("sim_time", duration=np.timedelta64(int(msg.time_usec), "us"))
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        rec.log(raw_entity(*sender, name), rr.AnyValues(**_raw_values(msg)))
        if name == "TANDEM_SIM_STATE":
            self._state(msg)
        elif name == "TANDEM_CONTROLLER_STATUS":
            self._status(msg)
        elif name == "MISSION_COUNT":
            self._mission_count, self._mission = msg.count, {}
        elif name == "MISSION_ITEM_INT":
            self._mission_item(msg)

    def text(self, text: str, severity: int, who: str) -> None:
        level = SEVERITY_LEVELS.get(severity, "INFO")
        self.rec.log("log", rr.TextLog(f"[{who}] {text}", level=level))

    def _state(self, msg) -> None:
        rec, v, b = self.rec, self.vehicle, self.bounds
        s = sim_state_arrays(msg)
        p = s.payload_pos
        self._trail.append(p)
        rec.log("world/payload", rr.Points3D([p], radii=0.04, colors=[(240, 240, 240)]))
        rec.log("world/payload_trail", rr.LineStrips3D([np.asarray(self._trail)], radii=0.005))
        thrust = v.thrust_coefficient * np.sum(s.rotor_speed.reshape(2, 4) ** 2, axis=1)
        for i in range(2):
            w, x, y, z = s.quad_q[i]
            rec.log(
                f"world/quad{i + 1}",
                rr.Transform3D(
                    translation=s.quad_pos[i], quaternion=rr.Quaternion(xyzw=[x, y, z, w])
                ),
            )
            rec.log(
                f"world/quad{i + 1}/thrust",
                rr.Arrows3D(vectors=[[0, 0, thrust[i] * self.cfg.thrust_arrow_m_per_n]]),
            )
            color = TAUT_COLOR if s.cable_taut[i] else SLACK_COLOR
            rec.log(
                f"world/cable{i + 1}",
                rr.LineStrips3D(
                    [[s.quad_pos[i], p]],
                    colors=[color],
                    labels=[f"{s.cable_tension[i]:.2f} N"],
                    radii=0.006,
                ),
            )
        for axis, value in zip("xyz", p, strict=True):
            rec.log(f"plots/payload/{axis}/actual", rr.Scalars(value))
        rec.log("plots/payload/x/bound", rr.Scalars(b.payload_x_min_m))
        for q in (1, 2):
            rec.log(f"plots/rotors/quad{q}", rr.Scalars(s.rotor_speed[4 * q - 4 : 4 * q]))
            rec.log(
                f"plots/rotors/quad{q}_limits", rr.Scalars([v.rotor_speed_min, v.rotor_speed_max])
            )
        alpha, beta = cable_angles(s.quad_pos, p)
        rec.log("plots/alpha/cables", rr.Scalars(np.degrees(alpha)))
        rec.log("plots/alpha/bounds", rr.Scalars([b.alpha_min_deg, b.alpha_max_deg]))
        rec.log("plots/beta/cables", rr.Scalars(np.degrees(beta)))
        lo, hi = b.beta_abs_min_deg, b.beta_abs_max_deg
        rec.log("plots/beta/bounds", rr.Scalars([-hi, -lo, lo, hi]))
        euler = np.degrees(euler_zyx(s.quad_q))
        for q in (1, 2):
            rec.log(f"plots/euler/quad{q}", rr.Scalars(euler[q - 1]))
        rec.log("plots/tension", rr.Scalars(s.cable_tension))
        if s.sim_status != self._sim_status:
            self._sim_status = s.sim_status
            self.text(f"sim status {SIM_STATUS_NAMES.get(s.sim_status, s.sim_status)}", 6, "rec")

    def _status(self, msg) -> None:
        rec = self.rec
        for axis, value in zip("xyz", msg.ref_pos, strict=True):
            rec.log(f"plots/payload/{axis}/reference", rr.Scalars(value))
        rec.log(
            "world/reference_point", rr.Points3D([msg.ref_pos], radii=0.03, colors=[(255, 0, 255)])
        )
        n = msg.horizon_len + 1
        pred = np.column_stack([msg.pred_x[:n], msg.pred_y[:n], msg.pred_z[:n]])
        rec.log("world/prediction", rr.LineStrips3D([pred], colors=[(255, 220, 0)], radii=0.008))
        solved = msg.qp_status != mav.TANDEM_QP_STATUS_NOT_RUN
        rec.log(
            "plots/solver/solve_time_ms", rr.Scalars(msg.solve_time * 1e3 if solved else np.nan)
        )
        rec.log("plots/solver/iterations", rr.Scalars(msg.iterations))
        rec.log("plots/solver/qp_status", rr.Scalars(msg.qp_status))
        rec.log("plots/solver/max_slack", rr.Scalars(msg.max_slack))
        rec.log("plots/solver/missed_deadlines", rr.Scalars(msg.missed_deadlines))
        rec.log("plots/solver/latency_ms", rr.Scalars(msg.latency * 1e3))
        if msg.mode != self._mode or msg.controller != self._controller:
            self._mode, self._controller = msg.mode, msg.controller
            ctrl = CONTROLLER_NAMES.get(msg.controller, msg.controller)
            self.text(f"mode {MODE_NAMES.get(msg.mode, msg.mode)}, controller {ctrl}", 6, "fc")

    def _mission_item(self, msg) -> None:
        try:
            _, pos, _ = decode_waypoint(msg)
        except ValueError:
            return
        self._mission[msg.seq] = pos
        if self._mission_count and len(self._mission) == self._mission_count:
            path = np.asarray([self._mission[i] for i in sorted(self._mission)])
            self.rec.log(
                "world/reference", rr.LineStrips3D([path], colors=[(255, 0, 255)], radii=0.004)
            )

    def announce(self, flight: dict, seq: int) -> None:
        self.rec.log(
            "static/flight",
            rr.AnyValues(**_prefixed("flight", {**flight, "announced_seq": seq})),
            static=True,
        )

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


# --------------------------------------------------------------------------- the node
class Recorder:
    """Bus callbacks enqueue; one writer thread logs in arrival order and rotates files."""

    def __init__(
        self, bus, static: dict, cfg: RecorderConfig, out_dir, name=None, connect_url=None
    ):
        """``out_dir`` None: no file (viewer only); ``name``: one file ``<out_dir>/<name>.rrd``."""
        self.bus = bus
        self.static = static
        self.cfg = cfg
        self.out_dir = None if out_dir is None else Path(out_dir)
        self.name = name
        self.connect_url = connect_url
        self.count_in = 0
        self.count_logged = 0
        self.files: list[Path] = []
        self._queue: queue.Queue = queue.Queue()
        self._texts = StatustextAssembler()
        self._held: list = []  # (msg, seq, wall) before the first announcement
        self._log: FlightLog | None = None
        self._lock = threading.Lock()
        self._text_id = 0
        self._controller = "unknown"  # control law of the last controller status heard
        self._stop = threading.Event()
        if out_dir is None:
            self._open(None)
        elif name is not None:
            self._open(self.out_dir / f"{name}.rrd")

    def on_message(self, msg, key) -> None:
        """Bus callback (Zenoh thread): stamp arrival order and wall time, enqueue."""
        with self._lock:
            seq = self.count_in
            self.count_in += 1
        self._queue.put((msg, seq, time.time()))

    def _open(self, path: Path | None) -> None:
        if self._log is not None:
            self._log.close()
        self._log = FlightLog(path, self.connect_url, self.static, self.cfg)
        if path is not None:
            self.files.append(path)
            LOG.info("recording to %s", path)

    def _write(self, msg, seq, wall) -> None:
        self._log.log(msg, seq, wall)
        self.count_logged += 1

    def _handle(self, msg, seq, wall) -> None:
        text = None
        if msg.get_type() == "STATUSTEXT":
            sender = (msg.get_srcSystem(), msg.get_srcComponent())
            text = self._texts.add(msg, sender)
        elif msg.get_type() == "TANDEM_CONTROLLER_STATUS":
            self._controller = CONTROLLER_NAMES.get(msg.controller, self._controller)
        flight = parse_announcement(text) if text and sender == tuple(keys.GROUND_STATION) else None
        if flight is not None and flight["controller"] not in CONTROLLER_NAMES.values():
            flight["controller"] = self._controller  # the ground did not know: the fc's last word
        if flight is not None and self.name is None:
            stamp = datetime.fromtimestamp(wall, UTC).strftime("%Y%m%dT%H%M%S.%fZ")
            stem = f"{stamp}-{flight['trajectory']}-{flight['controller']}.rrd"
            self._open(None if self.out_dir is None else self.out_dir / stem)
            for held in self._held:
                self._write(*held)
            self._held = []
        if self._log is None:
            self._held.append((msg, seq, wall))
            if len(self._held) >= IDLE_BUFFER_MAX:
                self._flush_held()
            return
        self._write(msg, seq, wall)
        if text is not None:
            who = {1: "fc", 25: "sim", 190: "gcs", 191: "rec"}.get(sender[1], str(sender[1]))
            self._log.text(text, msg.severity, who)
        if flight is not None:
            self._log.announce(flight, seq)
            path = self._log.path
            self.publish_text(
                mav.MAV_SEVERITY_INFO, recording_text(str(path.resolve()) if path else "")
            )

    def _flush_held(self) -> None:
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S.%fZ")
        self._open(self.out_dir / f"{stamp}-idle.rrd")
        held, self._held = self._held, []
        for item in held:
            self._write(*item)

    def publish_text(self, severity: int, text: str) -> None:
        self._text_id = self._text_id % 65535 + 1
        for m in statustext_messages(severity, text, self._text_id):
            self.bus.publish(m)

    def run(self) -> None:
        """Write until :meth:`stop`, then drain the queue, flush and close."""
        beat = threading.Thread(target=self._heartbeat_loop, daemon=True)
        beat.start()
        while not self._stop.is_set():
            try:
                item = self._queue.get(timeout=0.05)
            except queue.Empty:
                continue
            self._handle(*item)
        while True:
            try:
                self._handle(*self._queue.get_nowait())
            except queue.Empty:
                break
        if self._held:
            self._flush_held()
        if self._log is not None:
            self._log.close()
        beat.join(timeout=2.0)

    def stop(self) -> None:
        self._stop.set()

    def _heartbeat_loop(self) -> None:
        period = 1.0 / self.cfg.heartbeat_rate_hz
        while not self._stop.is_set():
            self.bus.publish(
                mav.MAVLink_heartbeat_message(
                    mav.MAV_TYPE_ONBOARD_CONTROLLER,
                    mav.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    mav.MAV_STATE_ACTIVE,
                    3,
                )
            )
            self._stop.wait(period)

    def report(self) -> str:
        files = ", ".join(str(f) for f in self.files) or "(none)"
        return f"recorder: {self.count_in} in, {self.count_logged} logged, files {files}"


def run_record(args) -> int:
    """``tandem-gcs record``: run the recorder until SIGINT/SIGTERM; exit 0 when counts agree."""
    from common.bounds import load_bounds
    from common.config import default_config_dir
    from common.vehicle import load_vehicle
    from messages.bus import Bus
    from messages.codec import Codec
    from messages.config import load_bus_config

    config_dir = Path(args.config) if args.config else default_config_dir()
    cfg = load_recorder_config(config_dir)
    static = {
        "vehicle": load_vehicle(config_dir),
        "bounds": load_bounds(config_dir),
        "config_files": {p.stem: p.read_text() for p in sorted(config_dir.glob("*.toml"))},
    }
    bus_cfg = load_bus_config(config_dir, node="recorder")
    if args.bus_connect:
        bus_cfg = bus_cfg.with_endpoints(connect=tuple(args.bus_connect.split(",")))
    out_dir = None if args.no_file else Path(args.out or cfg.out_dir)
    bus = Bus(bus_cfg, Codec(*keys.RECORDER))
    recorder = Recorder(bus, static, cfg, out_dir, name=args.name, connect_url=args.connect)
    stopping = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.set())
    subscription = bus.subscribe(None, recorder.on_message)
    writer = threading.Thread(target=recorder.run, name="recorder-writer")
    writer.start()
    while not stopping.wait(0.2):
        pass
    subscription.close()  # first: nothing arrives after the writer's final drain
    recorder.stop()
    writer.join()
    line = recorder.report()
    print(line, file=sys.stderr, flush=True)
    recorder.publish_text(mav.MAV_SEVERITY_INFO, line)
    time.sleep(0.1)
    bus.close()
    return 0 if recorder.count_in == recorder.count_logged else 1
