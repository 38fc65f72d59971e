"""The recorder's file rotation (recorder/rotation.py) without a bus or a file: real MAVLink
messages in, the actions the shell would carry out checked in order. The shell on the
in-memory bus is test_recorder_shell; real processes (kill -9, restarts) are test_recorder."""

from __future__ import annotations

import numpy as np

from messages import keys
from messages.announce import announcement_text
from messages.dialect import mavlink as mav
from messages.state import SimStateArrays, encode_sim_state
from messages.statustext import statustext_messages
from messages.vocabulary import Mode, SimStatus
from recorder.rotation import (
    Announce,
    Close,
    LogText,
    Open,
    RequestPlant,
    Rotation,
    Write,
    WritePlant,
    stamp,
)

WALL = 1_790_000_000.0  # s, the wall clock of the first message


def sent(msg, who):
    """``msg`` as heard from node ``who`` (packed: its header names the sender)."""
    msg.pack(mav.MAVLink(None, srcSystem=who[0], srcComponent=who[1]))
    return msg


def announcement(controller: str = "mpc"):
    text = announcement_text("spiral", controller, 6.0, 0.0)
    (msg,) = statustext_messages(mav.MAV_SEVERITY_INFO, text, 1)
    return sent(msg, keys.GROUND_STATION)


def state(tick: int, status: int = SimStatus.RUNNING):
    s = SimStateArrays(
        tick * 10_000, tick, np.zeros((2, 3)), np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)),
        np.zeros((2, 3)), np.zeros(3), np.zeros(3), np.ones(2), np.ones(2, bool), np.zeros(8),
        status,
    )  # fmt: skip
    return sent(encode_sim_state(s), keys.SIMULATOR)


def controller_status(mode: int, controller: int = 0):  # 0: mpc, 1: lqr
    msg = mav.MAVLink_tandem_controller_status_message(
        time_usec=0,
        tick=0,
        controller=controller,
        mode=mode,
        qp_status=0,
        failsafe=0,
        solve_time=0.0,
        iterations=0,
        cost=0.0,
        max_slack=0.0,
        deadline_slack=0.0,
        missed_deadlines=0,
        latency=0.0,
        ref_pos=[0.0] * 3,
        horizon_len=0,
        pred_x=[0.0] * 16,
        pred_y=[0.0] * 16,
        pred_z=[0.0] * 16,
    )
    return sent(msg, keys.FLIGHT_CONTROLLER)


def reset_command():
    msg = mav.MAVLink_command_long_message(
        *keys.SIMULATOR, mav.MAV_CMD_TANDEM_RESET, 0, 0, 0, 0, 0, 0, 0, 0
    )
    return sent(msg, keys.GROUND_STATION)


class Feed:
    """Messages into a Rotation in arrival order (seq from 0, 10 ms of wall time apart)."""

    def __init__(self, rotation: Rotation):
        self.rotation, self.seq = rotation, 0

    def __call__(self, msg) -> list:
        wall = WALL + 0.01 * self.seq
        actions = self.rotation.heard(msg, self.seq, wall, now_wall_s=wall)
        self.seq += 1
        return actions

    @property
    def wall(self) -> float:
        return WALL + 0.01 * self.seq


def writes(actions) -> list[int]:
    return [a.item[1] for a in actions if isinstance(a, Write)]


def test_an_announced_flight_opens_its_file_with_what_was_held_and_is_answered():
    feed = Feed(Rotation(hold_max=100, tail_s=1.0))
    assert feed(state(0)) == [] and feed(state(1)) == []  # held: no file open
    ann = announcement()
    actions = feed(ann)
    assert actions == [
        Open(f"{stamp(WALL + 0.02)}-spiral-mpc.rrd"),
        RequestPlant(),  # no TANDEM_PLANT heard yet
        Write((actions[2].item[0], 0, WALL)),
        Write((actions[3].item[0], 1, WALL + 0.01)),
        Write((ann, 2, WALL + 0.02)),
        LogText(
            announcement_text("spiral", "mpc", 6.0, 0.0),
            mav.MAV_SEVERITY_INFO,
            "gcs",
            2,
            WALL + 0.02,
        ),  # fmt: skip
        actions[6],
    ]
    assert isinstance(actions[6], Announce) and actions[6].seq == 2
    assert actions[6].flight["trajectory"] == "spiral"
    assert writes(feed(state(2))) == [3]  # into the open file


def test_the_file_closes_a_tail_after_the_mission_ends_and_later_messages_are_held():
    rotation = Rotation(hold_max=100, tail_s=1.0)
    feed = Feed(rotation)
    feed(announcement())
    feed(controller_status(Mode.MISSION))
    assert rotation.flight == "mission"
    feed(controller_status(Mode.HOLD))  # the mission ended at this message's wall time
    ended = feed.wall - 0.01
    assert rotation.flight == ("ended", ended)
    assert rotation.tail_done(ended + 0.5) == []
    assert rotation.tail_done(ended + 1.0) == [Close("closed")]
    assert not rotation.open and rotation.flight is None
    assert feed(state(5)) == [] and len(rotation.held) == 1


def test_a_divergence_ends_the_flight_too_and_a_reset_in_its_tail_closes_the_file_before_it():
    rotation = Rotation(hold_max=100, tail_s=10.0)
    feed = Feed(rotation)
    feed(announcement())
    feed(state(1, SimStatus.DIVERGED))
    assert isinstance(rotation.flight, tuple)
    actions = feed(reset_command())
    assert actions == [Close("closed")]  # the command goes into the next case's file
    assert rotation.held and rotation.held[0][1] == 2


def test_a_new_announcement_closes_the_flight_before_it_and_the_plant_goes_into_each_file():
    rotation = Rotation(hold_max=100, tail_s=1.0)
    feed = Feed(rotation)
    feed(announcement())
    plant = sent(
        mav.MAVLink_tandem_plant_message(
            0,
            [1.0, 1.0],
            1.0,
            [0.1] * 3,
            1.0,
            1e-5,
            1e-6,
            0.2,
            9.81,
            0.0,
            [0.0] * 3,
            [0.0] * 3,
            0.0,
            1.0,
            0,
            1000,
        ),  # fmt: skip
        keys.SIMULATOR,
    )
    assert feed(plant)[0] == WritePlant(plant)
    actions = feed(announcement())
    assert actions[:3] == [Close("next_flight"), actions[1], WritePlant(plant)]
    assert isinstance(actions[1], Open) and RequestPlant() not in actions


def test_an_unknown_controller_is_named_by_the_fc_and_a_full_hold_goes_to_an_idle_file():
    rotation = Rotation(hold_max=3, tail_s=1.0)
    feed = Feed(rotation)
    feed(controller_status(Mode.HOLD, 1))
    feed(state(0))
    actions = feed(state(1))  # the third held message fills the hold
    assert actions[0] == Open(f"{stamp(WALL + 0.02)}-idle.rrd") and writes(actions) == [0, 1, 2]
    open_ = feed(announcement(controller="?"))[1]
    assert isinstance(open_, Open) and open_.name.endswith("-spiral-lqr.rrd")


def test_a_fixed_file_never_rotates_and_a_resumed_flight_follows_its_mission():
    fixed = Rotation(hold_max=100, tail_s=0.0, fixed=True)
    fixed.started(resumed=False)
    feed = Feed(fixed)
    assert not any(isinstance(a, Open | Close) for a in feed(announcement()))
    feed(controller_status(Mode.MISSION))
    feed(controller_status(Mode.HOLD))
    assert fixed.tail_done(WALL + 100) == [] and fixed.stopped(WALL) == [Close("recorder_stop")]
    resumed = Rotation(hold_max=100, tail_s=0.0)
    resumed.started(resumed=True)
    feed = Feed(resumed)
    assert writes(feed(controller_status(Mode.HOLD))) == [0]  # ended while no recorder ran
    assert resumed.tail_done(WALL + 0.01) == [Close("closed")]
    feed(state(0))
    assert resumed.stopped(WALL + 5)[0] == Open(f"{stamp(WALL + 5)}-idle.rrd")
