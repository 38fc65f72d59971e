"""MAV_CMD_TANDEM_LOAD_CASE's parts without a stack (issue 27): who may send it, which node
takes it, and what a warm campaign stack keeps of its first case's config."""

from __future__ import annotations

import tomllib

from common.config import default_config_dir
from flight.commands import LoadCase, decode_command
from ground.campaign.config import config_texts
from ground.campaign.run import WARM_BATCH_S, WARM_FILES, WARM_TAIL_S, stack_key, warm_texts
from messages import keys
from messages.config import load_bus_config, role_table
from messages.dialect import mavlink as mav
from sim.commands import LoadCaseRequest, decode_sim_command


def load_case(target: tuple[int, int], sender: tuple[int, int]):
    msg = mav.MAVLink_command_long_message(*target, mav.MAV_CMD_TANDEM_LOAD_CASE, 0, *[0.0] * 7)
    msg._header = mav.MAVLink_header(msg.id, srcSystem=sender[0], srcComponent=sender[1])
    return msg


def test_only_ground_stations_may_load_a_case():
    roles = role_table(load_bus_config(default_config_dir(), verify_keyring=False).security)
    msg = load_case(tuple(keys.SIMULATOR), tuple(keys.GROUND_STATION))
    assert roles.allowed(tuple(keys.GROUND_STATION), msg)
    for other in (keys.FLIGHT_CONTROLLER, keys.SIMULATOR, keys.RECORDER):
        assert not roles.allowed(tuple(other), msg), other  # dropped and counted by the bus


def test_sim_and_fc_each_take_the_command_addressed_to_them():
    ground, sim, fc = (
        tuple(keys.GROUND_STATION),
        tuple(keys.SIMULATOR),
        tuple(keys.FLIGHT_CONTROLLER),
    )
    assert decode_sim_command(load_case(sim, ground), *sim) == LoadCaseRequest(ground)
    assert decode_sim_command(load_case(fc, ground), *sim) is None
    assert decode_command(load_case(fc, ground), *fc, ("mpc", "lqr")) == LoadCase()
    assert decode_command(load_case(sim, ground), *fc, ("mpc", "lqr")) is None


def test_a_warm_stack_keeps_all_but_its_warm_files_and_answers_its_ground_soon():
    texts = config_texts(default_config_dir())
    warm = warm_texts(texts)
    recorder = tomllib.loads(warm["recorder.toml"])
    assert recorder["flight_tail_s"] == WARM_TAIL_S and recorder["batch_s"] == WARM_BATCH_S
    assert {n for n in texts if warm[n] != texts[n]} == {"recorder.toml"}
    other = {**texts, "sim.toml": texts["sim.toml"] + "\n# another case\n"}
    assert stack_key(other) == stack_key(texts)  # a warm file: the same stack takes it
    assert "timing.toml" not in WARM_FILES and "vehicle.toml" not in WARM_FILES
    timing = {**texts, "timing.toml": texts["timing.toml"] + "\n# another case\n"}
    assert stack_key(timing) != stack_key(texts)  # a new stack
