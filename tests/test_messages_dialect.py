"""The dialect: id block free in pymavlink's all.xml, fits MAVLink 2, documented, regenerates exactly."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pymavlink

from messages.dialect import TANDEM_COMMAND_IDS, TANDEM_MESSAGE_IDS, mavlink
from messages.generate import DIALECT_XML, GENERATED, generate_source

DIALECTS = Path(pymavlink.__file__).resolve().parent / "dialects" / "v20"


def all_xml_definitions():
    """(message ids, MAV_CMD values, enum names) of all.xml and every file it includes."""
    seen, todo = set(), ["all.xml"]
    msg_ids, cmd_ids, enums = set(), set(), set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        root = ET.parse(DIALECTS / name).getroot()
        todo += [inc.text.strip() for inc in root.iter("include")]
        msg_ids |= {int(m.get("id")) for m in root.iter("message")}
        for enum in root.iter("enum"):
            enums.add(enum.get("name"))
            if enum.get("name") == "MAV_CMD":
                cmd_ids |= {int(e.get("value")) for e in enum.iter("entry")}
    assert len(seen) > 10 and "common.xml" in seen
    return msg_ids, cmd_ids, enums


def tandem_xml():
    return ET.parse(DIALECT_XML).getroot()


def test_id_block_collides_with_nothing_in_all_xml():
    msg_ids, cmd_ids, enums = all_xml_definitions()
    assert 0 in msg_ids and 16 in cmd_ids  # HEARTBEAT, MAV_CMD_NAV_WAYPOINT: the parse saw them
    ours = [int(m.get("id")) for m in tandem_xml().iter("message")]
    assert sorted(ours) == sorted(TANDEM_MESSAGE_IDS)
    assert all(52500 <= i < 52560 for i in ours + list(TANDEM_COMMAND_IDS))
    assert not set(ours) & msg_ids
    assert not set(TANDEM_COMMAND_IDS) & cmd_ids
    new_enums = {e.get("name") for e in tandem_xml().iter("enum")} - {"MAV_CMD"}
    assert new_enums and not new_enums & enums


def test_payloads_fit_mavlink2_and_match_the_documented_sizes():
    assert mavlink.MAVLink_tandem_sim_state_message.unpacker.size == 182
    assert mavlink.MAVLink_tandem_controller_status_message.unpacker.size == 247
    for msg_id in TANDEM_MESSAGE_IDS:
        assert mavlink.mavlink_map[msg_id].unpacker.size <= 255


def test_every_custom_field_and_entry_is_documented():
    root = tandem_xml()
    for message in root.iter("message"):
        assert message.find("description").text.strip()
        for field in message.iter("field"):
            assert field.text and len(field.text.strip()) > 10, field.get("name")
            has_units = field.get("units") or field.get("enum") or field.get("name") == "tick"
            documented_unitless = any(
                w in field.text for w in ("dimensionless", "bitmask", "index", "count", "SI unit")
            )
            assert has_units or documented_unitless, f"{field.get('name')}: units?"
            if field.get("type").startswith("float"):
                assert field.get("type").split("[")[0] == "float"  # float32 everywhere
        time_field = message.find("field")
        assert time_field.get("name") == "time_usec" and time_field.get("type") == "uint64_t"
    for entry in root.iter("entry"):
        assert entry.find("description").text.strip()


def test_custom_commands_are_in_the_generated_mav_cmd_enum():
    mav_cmd = mavlink.enums["MAV_CMD"]
    assert mav_cmd[mavlink.MAV_CMD_TANDEM_TIMED_WAYPOINT].name == "MAV_CMD_TANDEM_TIMED_WAYPOINT"
    assert mav_cmd[mavlink.MAV_CMD_TANDEM_SET_CONTROLLER].name == "MAV_CMD_TANDEM_SET_CONTROLLER"
    assert mavlink.MAV_CMD_COMPONENT_ARM_DISARM in mav_cmd  # common.xml kept
    assert mavlink.TANDEM_MODE_GOTO == 3 and mavlink.TANDEM_CONTROLLER_LQR == 1


def test_regeneration_reproduces_the_committed_module_byte_for_byte():
    assert generate_source() == GENERATED.read_text()


def test_the_python_enums_hold_exactly_the_dialects_entries():
    from messages.vocabulary import DIALECT_ENUMS, Mode, SimStatus, name_of

    for dialect_name, (enum, prefix) in DIALECT_ENUMS.items():
        entries = {
            e.name.removeprefix(prefix): value
            for value, e in mavlink.enums[dialect_name].items()
            if not e.name.endswith("_ENUM_END")
        }
        assert {m.name: m.value for m in enum} == entries, dialect_name
    assert str(Mode.HOLD) == "HOLD" and name_of(SimStatus, 3) == "DIVERGED"
    assert name_of(Mode, 99) == "?99"


def test_flag_names_and_the_status_line_name_the_bits_set():
    from ground.status import failsafe_text
    from messages.vocabulary import Failsafe, flag_names

    bits = int(Failsafe.STATE_LOST | Failsafe.DEADLINE) | 1 << 15  # and a bit the dialect lacks
    assert flag_names(Failsafe, bits) == ["STATE_LOST", "DEADLINE"]
    assert failsafe_text(bits) == "state lost, deadline"
    both = int(Failsafe.GCS_LOST | Failsafe.BOUNDS)
    assert failsafe_text(both) == "gcs lost, bounds"
    assert failsafe_text(both, mission=False) == "bounds"  # GCS loss acts only in a mission
    assert failsafe_text(0) == "none"
