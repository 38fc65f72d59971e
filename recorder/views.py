"""One flight's recording (:class:`FlightLog`): the raw messages and the views for people,
``world/...`` (3D scene), ``plots/...`` (time series), ``log`` (text), ``static/...``, written
batch by batch as columns into its segmented file.

Every message is logged raw under ``bus/<sysid>/<compid>/<NAME>`` (AnyValues, one row per
message; timeline ``msg_seq`` = arrival order, ``sim_time`` = simulator time, ``wall_time``):
that is what ``report`` reads back. Each entity's rows of a batch go out as columns
(``send_columns``), so the cost per message is small and flat."""

from __future__ import annotations

import dataclasses
import logging
import uuid
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from common.bounds import StateBounds
from common.vehicle import VehicleParams
from messages.columns import wire_columns
from messages.dialect import CONTROLLER_NAMES
from messages.mission import decode_waypoint
from messages.state import cable_angles, euler_zyx
from messages.vocabulary import Mode, QpStatus, SimStatus, name_of
from recorder.blueprint import default_blueprint
from recorder.columns import (
    MessageGroup,
    prefixed,
    raw_columns,
    raw_entity,
    raw_values,
    time_columns,
)
from recorder.segments import (
    APP_ID,
    SegmentedFile,
)

LOG = logging.getLogger("tandem.recorder")
LIVE_FLUSH_TIMEOUT_S = 1.0  # for a live viewer (loopback) to take what is left at the stop
TAUT_COLOR, SLACK_COLOR = (40, 200, 80), (230, 50, 50)
SEVERITY_LEVELS = {0: "CRITICAL", 1: "CRITICAL", 2: "CRITICAL", 3: "ERROR", 4: "WARN"}


class FlightLog:
    """One Rerun recording (file and/or viewer) and the mapping of messages onto entities.

    :meth:`log` adds a message's rows to the current batch; :meth:`flush` sends the batch.
    """

    def __init__(
        self,
        path: Path | None,
        connect_url: str | None,
        static: dict,
        cfg,
        segment_s=None,
        resume_id: str | None = None,
        seq_base: int = 0,
    ):
        """``resume_id``: continue ``path``'s segment folder, whose recording this is;
        ``seq_base``: added to every ``msg_seq`` (a resumed file's numbering goes on)."""
        self.path = path
        self.cfg = cfg
        self.vehicle: VehicleParams = static["vehicle"]
        self.bounds: StateBounds = static["bounds"]
        recording_id = resume_id or str(uuid.uuid4())
        self.streams: list[rr.RecordingStream] = []
        self.file: SegmentedFile | None = None
        self._last: tuple[float, int] | None = None  # (wall s, msg_seq) of the last message
        self._batch_wall: float | None = None  # wall s of this batch's first message
        self._seq_base = seq_base
        if path is not None:
            rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
            segment_s = segment_s or cfg.segment_s
            resume = resume_id is not None
            self.file = SegmentedFile(path, rec, segment_s, cfg.compact_segments, resume)
            self.streams.append(rec)
        if connect_url:
            viewer = rr.RecordingStream(APP_ID, recording_id=recording_id)
            viewer.set_sinks(rr.GrpcSink(connect_url), default_blueprint=default_blueprint())
            if path is not None:
                viewer.send_recording_name(path.stem)
            self.streams.append(viewer)
        self._groups: dict[str, MessageGroup] = {}  # this batch's messages per raw entity
        self._texts: list = []  # this batch's text log lines: (t, text, level)
        self._extra: list = []  # (entity, t, archetype) rows outside the views (mission path)
        self._trail: deque = deque(maxlen=cfg.trail_points)
        # (first, last) (seq, wall, sim_us) of the states in the file
        self._state_span: tuple[Any, ...] | None = None
        # the last simulator time heard (sim_time of untimed messages)
        self._sim_us: int | None = None
        self._mode = self._sim_status = self._controller = None
        self._mission_count = 0
        self._mission: dict[int, np.ndarray] = {}
        self._log_static(static)

    def _static(self, entity: str, archetype) -> None:
        for rec in self.streams:
            rec.log(entity, archetype, static=True)

    def _log_static(self, static: dict) -> None:
        v, b = self.vehicle, self.bounds
        self._static("static/vehicle", rr.AnyValues(**prefixed("vehicle", dataclasses.asdict(v))))
        self._static("static/bounds", rr.AnyValues(**prefixed("bounds", dataclasses.asdict(b))))
        for name, text in static["config_files"].items():
            self._static(f"static/config/{name}", rr.TextDocument(text))
        self._static("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP)
        half = (v.arm_length, v.arm_length, self.cfg.quad_box_height_m / 2)
        for i, color in ((1, (60, 120, 230)), (2, (230, 140, 40))):
            self._static(
                f"world/quad{i}/body",
                rr.Boxes3D(half_sizes=[half], colors=[color], fill_mode="solid"),
            )
        self._static(
            "world/payload",
            rr.Points3D.from_fields(radii=[0.04], colors=[(240, 240, 240)]),
        )
        self._static("world/payload_trail", rr.LineStrips3D.from_fields(radii=[0.005]))
        for i in (1, 2):
            self._static(f"world/cable{i}", rr.LineStrips3D.from_fields(radii=[0.006]))
        self._static(
            "world/reference_point", rr.Points3D.from_fields(radii=[0.03], colors=[(255, 0, 255)])
        )
        self._static(
            "world/prediction",
            rr.LineStrips3D.from_fields(radii=[0.008], colors=[(255, 220, 0)]),
        )
        rotors = [f"q{q} rotor {r}" for q in (1, 2) for r in range(1, 5)]
        for q in (1, 2):
            self._static(f"plots/rotors/quad{q}", rr.SeriesLines(names=rotors[4 * q - 4 : 4 * q]))
        limits = rr.SeriesLines(names=["min", "max"], colors=[(200, 0, 0), (200, 0, 0)])
        for path in ("plots/rotors/quad1_limits", "plots/rotors/quad2_limits"):
            self._static(path, limits)
        self._static("plots/alpha/bounds", limits)
        self._static("plots/beta/bounds", rr.SeriesLines(names=["-max", "-min", "min", "max"]))
        self._static("plots/alpha/cables", rr.SeriesLines(names=["alpha 1", "alpha 2"]))
        self._static("plots/beta/cables", rr.SeriesLines(names=["beta 1", "beta 2"]))
        self._static("plots/tension", rr.SeriesLines(names=["cable 1", "cable 2"]))
        for q in (1, 2):
            self._static(f"plots/euler/quad{q}", rr.SeriesLines(names=["phi", "theta", "psi"]))
        self._static("plots/payload/x/bound", rr.SeriesLines(names=["x min"], colors=[(200, 0, 0)]))

    # -------------------------------------------------------------- per message
    def log(self, msg, seq: int, wall_s: float) -> None:
        """Add one message to the batch (sent by :meth:`flush`)."""
        name = msg.get_type()
        if hasattr(msg, "time_usec") and name != "HEARTBEAT":
            self._sim_us = int(msg.time_usec)
        seq += self._seq_base
        t = (seq, wall_s, self._sim_us)
        self._last = (wall_s, seq)
        if self._batch_wall is None:
            self._batch_wall = wall_s
        entity = raw_entity(msg.get_srcSystem(), msg.get_srcComponent(), name)
        group = self._groups.get(entity)
        if group is None:
            group = self._groups[entity] = MessageGroup()
        group.add(msg, t)
        if name == "TANDEM_SIM_STATE" and msg.sim_status != self._sim_status:
            self._sim_status = msg.sim_status
            status = name_of(SimStatus, msg.sim_status)
            self._text(f"sim status {status}", 6, "rec", t)
        elif name == "TANDEM_CONTROLLER_STATUS" and (
            msg.mode != self._mode or msg.controller != self._controller
        ):
            self._mode, self._controller = msg.mode, msg.controller
            ctrl = CONTROLLER_NAMES.get(msg.controller, msg.controller)
            self._text(f"mode {name_of(Mode, msg.mode)}, controller {ctrl}", 6, "fc", t)
        elif name == "MISSION_COUNT":
            self._mission_count, self._mission = msg.count, {}
        elif name == "MISSION_ITEM_INT":
            self._mission_item(msg, t)

    def text(self, text: str, severity: int, who: str, seq: int, wall_s: float) -> None:
        """A line in the text log at the message (seq, wall_s) that carried it."""
        self._text(text, severity, who, (seq + self._seq_base, wall_s, self._sim_us))

    def _text(self, text: str, severity: int, who: str, t: tuple) -> None:
        self._texts.append((t, f"[{who}] {text}", SEVERITY_LEVELS.get(severity, "INFO")))

    def _send(self, entity: str, index: list, columns) -> None:
        for rec in self.streams:
            rec.send_columns(entity, indexes=index, columns=columns)

    def _state_views(self, g: MessageGroup, cols: dict, index: list) -> None:
        """3D scene and plots of a batch's simulator states (``cols``: their wire columns,
        :func:`messages.columns.wire_columns`), one row per state."""
        send, v, n = self._send, self.vehicle, len(g.msgs)
        p = cols["payload_pos"].astype(np.float64)
        quad_pos = cols["quad_pos"].astype(np.float64).reshape(n, 2, 3)
        quad_q = cols["quad_q"].astype(np.float64).reshape(n, 2, 4)
        rotor = cols["rotor_speed"].astype(np.float64)
        tension = cols["cable_tension"].astype(np.float64)
        taut = cols["cable_taut"].astype(np.int64)
        self._trail.extend(p)
        send("world/payload", index, rr.Points3D.columns(positions=p))
        thrust = v.thrust_coefficient * np.sum(rotor.reshape(n, 2, 4) ** 2, axis=2)
        for i in range(2):
            send(
                f"world/quad{i + 1}",
                index,
                rr.Transform3D.columns(
                    translation=quad_pos[:, i], quaternion=quad_q[:, i][:, [1, 2, 3, 0]]
                ),
            )
            arrows = np.zeros((n, 3))
            arrows[:, 2] = thrust[:, i] * self.cfg.thrust_arrow_m_per_n
            send(f"world/quad{i + 1}/thrust", index, rr.Arrows3D.columns(vectors=arrows))
            colors = np.where(((taut >> i) & 1)[:, None] == 1, TAUT_COLOR, SLACK_COLOR)
            send(
                f"world/cable{i + 1}",
                index,
                rr.LineStrips3D.columns(
                    strips=np.stack([quad_pos[:, i], p], axis=1),  # (n, 2, 3): one conversion
                    colors=colors.astype(np.uint8),
                    labels=[f"{x:.2f} N" for x in tension[:, i]],
                ),
            )
        for j, axis in enumerate("xyz"):
            send(f"plots/payload/{axis}/actual", index, rr.Scalars.columns(scalars=p[:, j]))
        for q in (1, 2):
            rotors = rr.Scalars.columns(scalars=rotor[:, 4 * q - 4 : 4 * q])
            send(f"plots/rotors/quad{q}", index, rotors)
        alpha, beta = cable_angles(quad_pos, p)
        send("plots/alpha/cables", index, rr.Scalars.columns(scalars=np.degrees(alpha)))
        send("plots/beta/cables", index, rr.Scalars.columns(scalars=np.degrees(beta)))
        euler = np.degrees(euler_zyx(quad_q))
        for q in (1, 2):
            send(f"plots/euler/quad{q}", index, rr.Scalars.columns(scalars=euler[:, q - 1]))
        send("plots/tension", index, rr.Scalars.columns(scalars=tension))
        first = (g.seq[0], g.wall[0], g.sim_us[0])
        self._state_span = (self._state_span or (first,))[:1] + (
            (g.seq[-1], g.wall[-1], g.sim_us[-1]),
        )
        send(
            "world/payload_trail",
            g.index(True, [n - 1]),
            rr.LineStrips3D.columns(strips=[np.asarray(self._trail)]),
        )

    def _bound_lines(self) -> None:
        """The constant bound lines, drawn from the file's first to its last state (at close)."""
        if self._state_span is None:
            return
        v, b = self.vehicle, self.bounds
        first, last = self._state_span
        edge = time_columns([first[0], last[0]], [first[1], last[1]], [first[2], last[2]])
        lo, hi = b.beta_abs_min_deg, b.beta_abs_max_deg
        for entity, values in (
            ("plots/rotors/quad1_limits", (v.rotor_speed_min, v.rotor_speed_max)),
            ("plots/rotors/quad2_limits", (v.rotor_speed_min, v.rotor_speed_max)),
            ("plots/payload/x/bound", (b.payload_x_min_m,)),
            ("plots/alpha/bounds", (b.alpha_min_deg, b.alpha_max_deg)),
            ("plots/beta/bounds", (-hi, -lo, lo, hi)),
        ):
            self._send(entity, edge, rr.Scalars.columns(scalars=np.tile(values, (2, 1))))

    def _estimate_views(self, cols: dict, index: list) -> None:
        """The fc's estimate (TANDEM_ESTIMATE) beside the truth's plots (``.../estimate``) and
        the estimator's own tab: standard deviations, innovation ratio, flags, gyro biases."""
        send = self._send
        x = cols["x"].astype(np.float64)  # (n, 26), the paper's order
        std = cols["std"].astype(np.float64)
        for j, axis in enumerate("xyz"):
            send(f"plots/payload/{axis}/estimate", index, rr.Scalars.columns(scalars=x[:, 2 * j]))
        send("plots/alpha/estimate", index, rr.Scalars.columns(scalars=np.degrees(x[:, [6, 16]])))
        send("plots/beta/estimate", index, rr.Scalars.columns(scalars=np.degrees(x[:, [8, 18]])))
        for q, first in ((1, 10), (2, 20)):
            euler = np.degrees(x[:, [first, first + 2, first + 4]])
            send(f"plots/euler/quad{q}/estimate", index, rr.Scalars.columns(scalars=euler))
        for entity, values in (
            ("payload_std_mm", std[:, [0, 2, 4]] * 1e3),
            ("cable_std_deg", np.degrees(std[:, [6, 8, 16, 18]])),
            ("innovation_ratio", cols["innovation_ratio"].astype(np.float64)),
            ("flags", cols["flags"].astype(np.float64)),
            ("gyro_bias_deg_s", np.degrees(cols["gyro_bias"].astype(np.float64))),
        ):
            send(f"plots/estimator/{entity}", index, rr.Scalars.columns(scalars=values))

    def _bias_views(self, cols: dict, index: list) -> None:
        """The estimator tab's accelerometer biases (TANDEM_IMU_BIAS, m/s^2, body FLU, quad 1
        x, y, z then quad 2) and their std."""
        for entity, field in (
            ("accel_bias_m_s2", "accel_bias"),
            ("accel_bias_std_m_s2", "accel_bias_std"),
        ):
            values = cols[field].astype(np.float64)
            self._send(f"plots/estimator/{entity}", index, rr.Scalars.columns(scalars=values))

    def _status_views(self, cols: dict, index: list) -> None:
        """Reference, prediction and solver plots of a batch's controller statuses (``cols``:
        their wire columns)."""
        send = self._send
        ref = cols["ref_pos"].astype(np.float64)
        for j, axis in enumerate("xyz"):
            send(f"plots/payload/{axis}/reference", index, rr.Scalars.columns(scalars=ref[:, j]))
        send("world/reference_point", index, rr.Points3D.columns(positions=ref))
        path = np.stack([cols["pred_x"], cols["pred_y"], cols["pred_z"]], axis=2)  # (n, K, 3)
        points = np.minimum(cols["horizon_len"].astype(np.int64) + 1, path.shape[1])
        if (points == points[0]).all():
            preds: Any = path[:, : points[0]].astype(np.float64)  # (n, N + 1, 3): one conversion
        else:
            preds = [x[:k].astype(np.float64) for x, k in zip(path, points, strict=True)]
        send("world/prediction", index, rr.LineStrips3D.columns(strips=preds))
        qp_status = cols["qp_status"]
        solve_ms = np.where(
            qp_status != QpStatus.NOT_RUN,
            cols["solve_time"].astype(np.float64) * 1e3,
            np.nan,
        )
        for entity, values in (
            ("solve_time_ms", solve_ms),
            ("iterations", cols["iterations"]),
            ("qp_status", qp_status),
            ("max_slack", cols["max_slack"]),
            ("missed_deadlines", cols["missed_deadlines"]),
            ("latency_ms", cols["latency"].astype(np.float64) * 1e3),
        ):
            send(
                f"plots/solver/{entity}",
                index,
                rr.Scalars.columns(scalars=np.asarray(values, float)),
            )

    def _mission_item(self, msg, t) -> None:
        try:
            _, pos, _ = decode_waypoint(msg)
        except ValueError:
            return
        self._mission[msg.seq] = pos
        if self._mission_count and len(self._mission) == self._mission_count:
            path = np.asarray([self._mission[i] for i in sorted(self._mission)])
            strips = rr.LineStrips3D(path[None], colors=[(255, 0, 255)], radii=0.004)
            self._extra.append(("world/reference", t, strips))

    def plant(self, msg) -> None:
        """``static/plant``: the vehicle the simulator integrates (its TANDEM_PLANT fields)."""
        values = {k: v for k, v in raw_values(msg).items() if k != "time_usec"}
        self._static("static/plant", rr.AnyValues(**prefixed("plant", values)))

    def announce(self, flight: dict, seq: int) -> None:
        entity = rr.AnyValues(**prefixed("flight", {**flight, "announced_seq": seq}))
        self._static("static/flight", entity)

    def flush(self) -> None:
        """Send the batch (one ``send_columns`` per entity) and flush the file; its last
        msg_seq is noted before its rows go out (:meth:`SegmentedFile.reserve`)."""
        if self.file is not None and self._last is not None and self._batch_wall is not None:
            self.file.reserve(self._last[1], self._batch_wall)
        self._batch_wall = None
        for entity, group in self._groups.items():
            name = entity.rsplit("/", 1)[-1]
            for part, timed in group.parts():
                index = part.index(timed)
                cols = wire_columns(part.msgs)
                self._send(entity, index, raw_columns(name, cols))
                if name == "TANDEM_SIM_STATE" and timed:
                    self._state_views(part, cols, index)
                elif name == "TANDEM_CONTROLLER_STATUS" and timed:
                    self._status_views(cols, index)
                elif name == "TANDEM_ESTIMATE" and timed:
                    self._estimate_views(cols, index)
                elif name == "TANDEM_IMU_BIAS" and timed:
                    self._bias_views(cols, index)
        self._groups = {}
        if self._texts:
            times, text, level = zip(*self._texts, strict=True)
            g = MessageGroup(seq=[t[0] for t in times], wall=[t[1] for t in times])
            g.sim_us = [t[2] for t in times]
            timed = all(us is not None for us in g.sim_us)
            self._send(
                "log", g.index(timed), rr.TextLog.columns(text=list(text), level=list(level))
            )
            self._texts = []
        for entity, t, archetype in self._extra:
            for rec in self.streams:
                rec.set_time("msg_seq", sequence=t[0])
                rec.set_time("wall_time", timestamp=t[1])
                if t[2] is not None:
                    rec.set_time("sim_time", duration=np.timedelta64(t[2], "us"))
                rec.log(entity, archetype)
        self._extra = []
        if self.file is not None:
            self.file.tick(self._last)

    def gap(self, from_wall: float, to_wall: float, seq: int) -> None:
        """A restarted recorder's gap: nothing heard from ``from_wall`` to ``to_wall`` (s)."""
        gap = max(0.0, to_wall - from_wall)
        if self.file is not None:
            self.file.gaps.append(gap)
        self.text(f"recorder restarted: {gap:.2f} s not recorded", 4, "rec", seq, to_wall)

    def close(self, end: str) -> Path | None:
        """Send what is left and close; the merged file (None without a file). The file first:
        the live viewer is best effort (under ``up --viewer`` it stops with the recorder), a
        flush it cannot take is logged and never costs the file."""
        self._bound_lines()
        self.flush()
        path = self.file.close(end) if self.file is not None else None
        for rec in self.streams[1 if self.file else 0 :]:
            try:
                rec.flush(timeout_sec=LIVE_FLUSH_TIMEOUT_S)
            except RuntimeError as exc:  # Rerun: "Flush timed out - not all log messages were sent"
                LOG.warning("live viewer: %s", exc)
            rec.disconnect()
        return path


# --------------------------------------------------------------------------- the node
