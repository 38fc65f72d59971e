"""What the vehicle does for its clients, between the bus and the UDP links: missions
uploaded to the fc and flown, go-tos, AUTO.TAKEOFF / AUTO.RTL / LAND, OFFBOARD, the geofence
passed on to the fc, the fc's reports, the ground-station loss action.

``Vehicle`` has no bus, no sockets and no clock: it talks through a ``Port`` (bridge/node.py's
shell, or a recorder in tests): publish on the bus, send to a client or every link, a
STATUSTEXT, a command to the fc whose answer comes back to a callable, the monotonic clock.
Client requests are answered through ``answer(result, text="")`` callables."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from bridge import auto_modes, commands, datalink, fence, px4
from bridge.bus_view import BusView
from bridge.geo import HomeProjection
from bridge.lifecycle import AutoStep, Lifecycle
from bridge.mission_plan import PlanError, TimedPlan, build_plan, validate
from bridge.mission_protocol import ClientMissions, FcUpload
from bridge.offboard import OffboardSetpoints, SetpointIn
from bridge.params import REAL32, ParamTable
from bridge.vehicle_params import Tunables
from common.geofence import UploadedFence
from messages import keys
from messages.dialect import mavlink as mav
from messages.fence import encode_zones
from messages.mission import encode_waypoints
from messages.vocabulary import Mode

VEHICLE_ID = keys.FLIGHT_CONTROLLER
"""The vehicle's autopilot 1/1: the fc on the bus, what UDP clients see."""


@dataclass
class FcTransfer:
    """The one mission or fence transfer to the fc under way, and who hears its result
    (MAV_MISSION_RESULT)."""

    upload: FcUpload
    on_done: Callable[[int], None]


class Port(Protocol):
    """The shell's side: where the vehicle's answers go (bridge/node.py)."""

    def publish(self, msg) -> None: ...  # on the bus, as 255/240

    def broadcast(self, msg) -> None: ...  # to every UDP link

    def send_to(self, link, addr, msg) -> None: ...  # to one client

    def text(
        self, severity: int, text: str, link=None, addr=None, key: str | None = None
    ) -> None: ...

    def to_fc(self, command: int, params: tuple, on_result: Callable) -> None: ...

    def now(self) -> float: ...  # monotonic s


class Vehicle:
    """The vehicle's behaviour toward clients over a ``Port``; ``seen``, ``tune`` and
    ``params`` are the shell's (shared, not copied)."""

    def __init__(
        self,
        port: Port,
        home: HomeProjection,
        seen: BusView,
        tune: Tunables,
        params: ParamTable,
        *,
        end_slack_s: float,
        max_items: int,
        offboard_timeout_s: float,
    ) -> None:
        self.port, self.home, self.seen, self.tune, self.params = port, home, seen, tune, params
        # the mission lifecycle: armed, mode, the running mission, OFFBOARD, LAND, AUTO
        self.life = Lifecycle(end_slack_s=end_slack_s)
        self.missions = ClientMissions(
            lambda items: validate(items, self.home, self.tune.limits, home_m=self.seen.home_m),
            self.mission_replaced,
            max_items,
            validate_fence=lambda items: fence.parse(items, self.home),
            on_fence=self.fence_replaced,
            forward_fence=self.forward_fence,
        )
        self.offboard = OffboardSetpoints(offboard_timeout_s)
        self.upload: FcTransfer | None = None  # one transfer to the fc at a time
        self._mission_current_sent: tuple[int, int, int] | None = None  # last broadcast

    def fc_mission_reply(self, msg) -> None:
        """The fc's MISSION_REQUEST[_INT] / MISSION_ACK to the bridge's upload."""
        if self.upload is not None:
            self.upload_step(self.upload.upload.handle(msg, self.port.now()))

    def poll_upload(self, now_s: float) -> None:
        """Retries and timeouts of the upload to the fc."""
        if self.upload is not None:
            self.upload_step(self.upload.upload.poll(now_s))

    def check_offboard(self, now_s: float) -> None:
        """OFFBOARD ends (AUTO.LOITER) when its setpoints stop for COM_OF_LOSS_T."""
        if self.life.offboard and not self.offboard.fresh(now_s):
            self.life.offboard_ended()
            self.port.text(mav.MAV_SEVERITY_WARNING, "offboard setpoints lost: AUTO.LOITER")
            hold = px4.tandem_mode_params(Mode.HOLD)
            self.port.to_fc(mav.MAV_CMD_DO_SET_MODE, hold, lambda r: None)

    def act(self, action: object, answer) -> None:
        """A client's command that the vehicle carries out (bridge/commands.py); any but
        DO_CHANGE_SPEED ends a running AUTO.TAKEOFF or AUTO.RTL first."""
        if not isinstance(action, commands.ChangeSpeed):
            self.life.auto_ended()  # a client's own command ends a TAKEOFF or RTL
        if isinstance(action, commands.ToFc):
            self.forward(action, answer)
        elif isinstance(action, commands.StartMission):
            self.start_mission(action.first_seq, answer)
        elif isinstance(action, commands.Goto):
            self.goto(action.target_m, answer)
        elif isinstance(action, commands.StartOffboard):
            self.start_offboard(answer)
        elif isinstance(action, commands.ChangeSpeed):
            self.change_speed(action.speed_m_s, answer)
        elif isinstance(action, commands.Takeoff):
            alt = self.tune.takeoff_alt_m if action.altitude_m is None else action.altitude_m
            takeoff = auto_modes.takeoff(self.seen.payload_m(), alt, self.seen.home_m)
            self.start_auto(takeoff, answer)
        elif isinstance(action, commands.ReturnToLaunch):
            rtl = auto_modes.return_to_launch(
                self.seen.payload_m(), self.tune.rtl_alt_m, self.seen.home_m
            )
            self.start_auto(rtl, answer)
        elif isinstance(action, commands.SetCurrent):
            self.set_current(action.seq, answer)

    def fc_report(self, armed: bool, mode: int, t_s: float | None = None) -> None:
        """The fc's armed state and TANDEM_MODE (for sim time ``t_s``, None: now) to the
        lifecycle, and the AUTO sequence's next step it asks for."""
        state = self.seen.state
        auto = self.life.fc_report(
            armed,
            mode,
            t_s,
            state.time_s if state is not None else 0.0,
            None if state is None else np.asarray(state.payload_pos),
            2.0 * self.tune.limits.acceptance_radius_m,
        )
        seq = auto.sequence
        if seq is None:
            return
        if auto.step is AutoStep.SHORT:
            self.port.text(mav.MAV_SEVERITY_WARNING, f"{seq.mode.name} stopped short of its target")
        elif auto.step is AutoStep.NEXT and seq.target is not None:
            self.publish_setpoint(seq.target)
        elif auto.step is AutoStep.LAND:
            self.auto_land(seq, lambda result, text="": None)

    def mission_replaced(self, items) -> None:
        self.life.mission_replaced()
        self.mission_current_changed()

    def update_progress(self) -> None:
        state = self.seen.state
        if state is None:
            return
        progress = self.life.progress(state.time_s, state.payload_pos)
        for seq in progress.reached:
            self.port.broadcast(mav.MAVLink_mission_item_reached_message(seq))
        if progress.land:
            self.forward(commands.ToFc(mav.MAV_CMD_NAV_LAND, (0.0,) * 7), lambda r: None)
        if progress.changed:
            self.mission_current_changed()

    def mission_current_changed(self) -> None:
        """MISSION_CURRENT to every link if it differs from the last one sent (PX4 sends it on
        a change and at its stream rate, never per state)."""
        msg = self.mission_current()
        if (msg.seq, msg.total, msg.mission_state) != self._mission_current_sent:
            self.send_mission_current()

    def send_mission_current(self) -> None:
        self.port.broadcast(self.mission_current_streamed())

    def mission_current_streamed(self):
        """MISSION_CURRENT now, remembered as the last one sent (its stream, or a change)."""
        msg = self.mission_current()
        self._mission_current_sent = (msg.seq, msg.total, msg.mission_state)
        return msg

    def mission_current(self):
        now = self.life.mission_current(len(self.missions.items))
        return mav.MAVLink_mission_current_message(now.seq, now.total, now.state)

    def start_mission(self, first_seq: int, answer) -> None:
        """Upload the client's mission (from ``first_seq``, starting where the payload is) to
        the fc, then select MISSION; ``answer(result, text)`` once done."""
        items = self.missions.items
        if not items:
            answer(mav.MAV_RESULT_DENIED, "no mission uploaded")
            return
        if self.life.flying_mission:
            answer(mav.MAV_RESULT_ACCEPTED, "")  # already flying it
            return
        # the plan starts where the payload is: any state from the last fc_lost_s will do (a
        # loaded machine stalls the stream for a moment; the payload barely moves meanwhile)
        state = self.seen.state
        if state is None or not self.seen.state_within(self.seen.fc_lost_s, self.port.now()):
            answer(mav.MAV_RESULT_TEMPORARILY_REJECTED, "no live vehicle state")
            return
        if self.upload is not None:
            answer(mav.MAV_RESULT_TEMPORARILY_REJECTED, "a mission upload to the fc is running")
            return
        first_seq = min(first_seq, len(items) - 1)
        try:
            plan = build_plan(
                items,
                state.payload_pos,
                self.tune.speed_m_s,
                self.home,
                self.tune.limits,
                first_seq,
                home_m=self.seen.home_m,
            )
        except PlanError as exc:
            answer(mav.MAV_RESULT_DENIED, f"mission refused: {exc}")
            return
        error = self.path_error(plan.positions_m)
        if error:
            answer(mav.MAV_RESULT_DENIED, f"mission refused: {error}")
            return
        fc_items = encode_waypoints(
            plan.times_s, plan.positions_m, plan.velocities_m_s, *VEHICLE_ID
        )

        upload = FcUpload(fc_items, VEHICLE_ID)
        count = len(items)
        self.upload = FcTransfer(upload, lambda r: self.uploaded(r, plan, count, first_seq, answer))
        self.upload_step(upload.start(self.port.now()))

    def uploaded(self, result: int, plan: TimedPlan, count: int, first_seq: int, answer) -> None:
        """The fc's MISSION_ACK of ``plan``: then MISSION is selected."""
        if result != mav.MAV_MISSION_ACCEPTED:
            answer(mav.MAV_RESULT_FAILED, f"the fc refused the mission (MISSION_ACK {result})")
            return
        self.port.to_fc(
            mav.MAV_CMD_DO_SET_MODE,
            px4.tandem_mode_params(Mode.MISSION),
            lambda ack: self.mission_selected(ack, plan, count, first_seq, answer),
        )

    def mission_selected(
        self, ack: int | None, plan: TimedPlan, count: int, first_seq: int, answer
    ) -> None:
        """The fc's answer to MISSION: the lifecycle runs ``plan`` (now, or on arming)."""
        state = self.seen.state  # heard when the mission was planned: never None again
        if ack == mav.MAV_RESULT_ACCEPTED and state is not None:
            self.life.mission_started(plan, count, first_seq, state.time_s)
            self.send_mission_current()
        answer(mav.MAV_RESULT_FAILED if ack is None else ack, "")

    def upload_step(self, replies) -> None:
        """The upload's frames to the fc; its end to its ``on_done``."""
        if self.upload is None:
            return
        upload, on_done = self.upload.upload, self.upload.on_done
        for msg in replies:
            self.port.publish(msg)
        if upload.result is not None:
            self.upload = None
            on_done(upload.result)

    def view(self) -> commands.VehicleView:
        return commands.VehicleView(
            armed=self.life.armed,
            has_mission=bool(self.missions.items),
            resume_seq=self.life.resume_seq,
            payload_m=self.seen.payload_m(),
            home_m=self.seen.home_m,
            setpoint_fresh=self.offboard.fresh(self.port.now()),
        )

    def set_current(self, seq: int, answer) -> None:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: a running mission flies to item
        ``seq`` next (re-planned from where the payload is); otherwise it starts there."""
        if not 0 <= seq < len(self.missions.items):
            answer(mav.MAV_RESULT_DENIED, f"no mission item {seq}")
            return
        if self.life.flying_mission:
            self.life.replan()  # re-plan from here
            self.start_mission(seq, answer)
            return
        self.life.select_item(seq)
        self.send_mission_current()
        answer(mav.MAV_RESULT_ACCEPTED)

    def forward(self, action: commands.ToFc, answer) -> None:
        cmd, params = action.command, action.params

        def done(result: int | None) -> None:
            if result == mav.MAV_RESULT_ACCEPTED:
                self.life.command_accepted(cmd, params)
                if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
                    self.fc_report(params[0] >= 0.5, self.life.mode)
            answer(result)

        self.port.to_fc(cmd, params, done)

    def start_auto(self, sequence: auto_modes.AutoSequence, answer) -> None:
        """Fly an AUTO.TAKEOFF / AUTO.RTL: every target inside the geofence, then the first."""
        errors = [self.outside(target) for target in sequence.targets]
        error = next((e for e in errors if e), "") or self.path_error(sequence.targets)
        if error:
            answer(mav.MAV_RESULT_DENIED, f"{sequence.mode.name}: {error}")
            return
        if not sequence.targets:  # already there
            if sequence.land_at_end:
                self.auto_land(sequence, answer)
            else:
                answer(mav.MAV_RESULT_ACCEPTED)
            return
        self.goto(sequence.targets[0], answer)
        self.life.auto_started(sequence)

    def auto_land(self, seq: auto_modes.AutoSequence, answer) -> None:
        """The last step of AUTO.RTL: the fc's land (reported AUTO.RTL until disarmed)."""
        self.life.auto_started(seq)

        def done(result: int | None) -> None:
            if result != mav.MAV_RESULT_ACCEPTED:
                self.life.auto_ended()
            answer(result)

        self.port.to_fc(mav.MAV_CMD_NAV_LAND, (0.0,) * 7, done)

    def goto(self, target_m, answer) -> None:
        error = self.outside(target_m) or self.path_error([target_m])
        if error:
            answer(mav.MAV_RESULT_DENIED, error)
            return
        self.life.offboard_ended()
        self.send_setpoint(target_m)
        answer(mav.MAV_RESULT_ACCEPTED)

    def outside(self, target_m) -> str:
        """Why a go-to target may not be flown, or "" (bridge/fence.py)."""
        x_min = self.tune.limits.payload_x_min_m
        return fence.target_error(self.uploaded_fence(), target_m, self.tune.limits.fence, x_min)

    def path_error(self, targets_m) -> str:
        """Why the legs from the payload through ``targets_m`` leave the uploaded geofence."""
        if self.seen.state is None:
            return ""
        return self.uploaded_fence().path_error(self.seen.state.payload_pos, targets_m)

    def uploaded_fence(self) -> UploadedFence:
        """The geofence as the fc checks it: GF_MAX_HOR/VER_DIST measured from home."""
        return self.tune.fence.at_home(self.seen.home_m)

    def forward_fence(self, items, peer, ids, ack_type: int) -> None:
        """A client's valid geofence (empty: cleared) to the fc, which stores and enforces it;
        the client gets the fc's MISSION_ACK (a refusal's reason is the fc's STATUSTEXT)."""

        def ack(result: int) -> None:
            self.port.send_to(
                peer[0], peer[1], mav.MAVLink_mission_ack_message(*ids, result, ack_type)
            )

        if self.upload is not None:
            busy = "geofence refused: an upload to the fc is running"
            self.port.text(mav.MAV_SEVERITY_WARNING, busy, *peer)
            ack(mav.MAV_MISSION_DENIED)
            return
        local = encode_zones(fence.parse(items, self.home), *VEHICLE_ID)
        upload = FcUpload(local, VEHICLE_ID, mission_type=mav.MAV_MISSION_TYPE_FENCE)

        def done(result: int) -> None:
            if result == mav.MAV_MISSION_ACCEPTED:
                self.missions.store_fence(items)
            ack(result)

        self.upload = FcTransfer(upload, done)
        self.upload_step(upload.start(self.port.now()))

    def ask_fc_fence(self) -> None:
        """MISSION_REQUEST_LIST (FENCE) to the fc, heard again after ``fc_lost_s``."""
        self.port.publish(
            mav.MAVLink_mission_request_list_message(*VEHICLE_ID, mav.MAV_MISSION_TYPE_FENCE)
        )

    def fc_fence_gone(self) -> None:
        """The fc stores no fence (it restarted: the fence lives as long as its process): the
        client's is dropped here too, and the clients are told."""
        if not self.missions.fence:
            return
        self.missions.store_fence([])
        self.port.text(mav.MAV_SEVERITY_WARNING, "geofence gone: the fc restarted; upload it again")

    def fence_replaced(self, items) -> None:
        """A geofence the fc accepted (or cleared): checked on every later mission start and
        go-to here too."""
        self.tune.fence = dataclasses.replace(self.tune.fence, zones=fence.parse(items, self.home))
        zones = len(self.tune.fence.zones)
        self.port.text(
            mav.MAV_SEVERITY_INFO, f"geofence: {zones} zone(s), with the simulator's box"
        )

    def send_setpoint(self, target_m) -> None:
        """A go-to target to the fc (a mission left for it resumes from its current item)."""
        self.life.setpoint_sent()
        self.publish_setpoint(target_m)

    def publish_setpoint(self, target_m) -> None:
        self.port.publish(self.offboard.target_message(target_m, *VEHICLE_ID))

    def start_offboard(self, answer) -> None:
        target = self.offboard.latest_m
        if target is None:
            answer(mav.MAV_RESULT_TEMPORARILY_REJECTED, "OFFBOARD needs a setpoint stream first")
            return
        error = self.outside(target)
        if error:
            answer(mav.MAV_RESULT_DENIED, error)
            return
        self.life.offboard_started()
        self.send_setpoint(target)
        answer(mav.MAV_RESULT_ACCEPTED)

    def setpoint(self, msg, link, addr) -> None:
        if msg.target_component not in (0, VEHICLE_ID.compid):
            return
        flying = self.life.offboard and self.life.armed
        turn, target = self.offboard.receive(
            msg.coordinate_frame, msg.type_mask, (msg.x, msg.y, msg.z), self.port.now(), flying
        )
        if turn is SetpointIn.BAD_FRAME:
            only = "offboard: LOCAL_NED position setpoints only"
            self.port.text(mav.MAV_SEVERITY_WARNING, only, link, addr, key="setpoint-frame")
        elif turn is SetpointIn.MOVE:
            error = self.outside(target) or self.path_error([target])
            if error:
                self.port.text(mav.MAV_SEVERITY_WARNING, f"offboard: {error}", key="setpoint-fence")
                return
            self.send_setpoint(target)

    def change_speed(self, speed_m_s: float | None, answer) -> None:
        """DO_CHANGE_SPEED: the mean leg speed of translated missions (TDM_WP_SPEED); a
        running mission is re-planned at it from where the payload is."""
        if speed_m_s is not None:
            error = self.params.set("TDM_WP_SPEED", speed_m_s, REAL32).text
            if error:
                answer(mav.MAV_RESULT_DENIED, error)
                return
        if self.life.flying_mission:
            self.start_mission(self.life.replan(), answer)
            return
        answer(mav.MAV_RESULT_ACCEPTED)

    def datalink_lost(self) -> None:
        """The UDP ground stations fell silent: NAV_DLL_ACT's action, if armed."""
        action = self.tune.dll_action if self.life.armed else datalink.DISABLED
        self.port.text(
            mav.MAV_SEVERITY_CRITICAL,
            f"GCS link lost: {datalink.ACTIONS[action]} (NAV_DLL_ACT {self.tune.dll_action})",
        )
        if action == datalink.HOLD:
            self.life.offboard_ended()
            self.port.to_fc(
                mav.MAV_CMD_DO_SET_MODE, px4.tandem_mode_params(Mode.HOLD), lambda r: None
            )
        elif action == datalink.RETURN:
            payload = self.view().payload_m
            rtl = auto_modes.return_to_launch(payload, self.tune.rtl_alt_m, self.seen.home_m)
            self.start_auto(rtl, lambda result, text="": None)
        elif action == datalink.LAND:
            self.life.auto_ended()
            land = commands.ToFc(mav.MAV_CMD_NAV_LAND, (0.0,) * 7)
            self.forward(land, lambda result, text="": None)
