"""Issue 12 on real processes: every rogue input of the issue's table, unsigned, signed with a
wrong key, signed with another node's key, from an unknown sender, from a keyed node outside
its role, and replayed, is refused and counted by the receiving node, and the flight is
bit-identical to a clean one; forged GCS heartbeats do not hold off the GCS-loss failsafe.

Two lockstep stacks side by side (tandem-sim, tandem-fc run, tandem-gcs fly, private ports,
security on, each its own key ring) fly the same 6 s step-start spiral + 2 s of HOLD; in the
"rogue" stack a raw Zenoh session (no Bus, no keys of the stack's ring except where a case
says so) connected to the fc and the simulator injects forged frames at ~40 Hz for the whole
flight and the GCS-loss wait after it, and replays frames it captured from the real senders.
The payload trace (tests/test_seams_identical.py) of both stacks must be equal.
"""

from __future__ import annotations

import ast
import json
import re
import secrets
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import zenoh

from common.timing import load_timing
from messages import keys
from messages.codec import Codec
from messages.config import load_bus_config
from messages.dialect import mavlink as mav
from messages.keyring import key_path, read_key
from messages.signing import now_timestamp, sign_frame
from tests.sil import Node, Tap, gcs, make_config_dir, summary_of, wait_heard
from tests.test_seams_identical import trace

pytestmark = pytest.mark.slow

FLY = ("spiral", "--no-blend", "--duration", "6")
END_US = 8_000_000
SECURE = {"bus.toml": [(r"^enabled = (true|false)", "enabled = true")]}
FRAME_LAYER = {
    "bus.toml": [
        (r"^enabled = (true|false)", "enabled = true"),
        (r"^zenoh_tls = (true|false)", "zenoh_tls = false"),
    ]
}
"""Zenoh TLS off: the rogue reaches the bus as if it had got past the transport, so the
frame layer (signatures, replay windows, roles) is what refuses it."""
GCS, FC, SIM, REC = keys.GROUND_STATION, keys.FLIGHT_CONTROLLER, keys.SIMULATOR, keys.RECORDER
FOREIGN = keys.NodeId(66, 1)
EXCHANGE = {"TANDEM_SIM_STATE": FC, "HIL_ACTUATOR_CONTROLS": SIM}
"""The lockstep exchange's kinds and their addressee (messages/README.md): a rogue's
frames of these kinds go to the addressed key, where the addressee reads them."""
GCS_LOST_TEXT = "GCS heartbeat lost"


def rogue_messages(state) -> list[tuple[str, object]]:
    """The issue's rogue inputs (target node, message); ``state`` = a real sim state or None."""
    out = [
        ("fc", mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                0, 21196, 0, 0, 0, 0, 0)),
        ("fc", mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_DO_SET_MODE, 0,
                                                1, mav.TANDEM_MODE_HOLD, 0, 0, 0, 0, 0)),
        ("fc", mav.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b110111111000, 1000.0, 0, -1.0,
            0, 0, 0, 0, 0, 0, 0, 0)),
        ("fc", mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID,
                                             0, 0, mav.MAV_STATE_ACTIVE, 3)),
        ("fc", mav.MAVLink_mission_count_message(1, 1, 2, 0)),
        ("fc", mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_MISSION_START, 0,
                                                0, 0, 0, 0, 0, 0, 0)),
        ("sim", mav.MAVLink_hil_actuator_controls_message(
            state.time_usec if state else 0, [0.0] * 16, 129, 1)),
    ]  # fmt: skip
    if state is not None:
        fake = mav.MAVLink_tandem_sim_state_message(
            **{f: getattr(state, f) for f in state.get_fieldnames()}
        )
        fake.payload_pos = [state.payload_pos[0] + 1.0, *state.payload_pos[1:]]
        out.append(("fc", fake))
    return out


def natural_sender(msg) -> keys.NodeId:
    """The identity a message kind legitimately comes from."""
    name = msg.get_type()
    return {"TANDEM_SIM_STATE": SIM, "HIL_ACTUATOR_CONTROLS": FC}.get(name, GCS)


class Rogue:
    """A raw Zenoh session on the stack's endpoints: forges, and replays what it captured."""

    def __init__(self, cfg_dir: Path) -> None:
        bus = load_bus_config(cfg_dir, env={})
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        # it listens where the (absent) recorder would: every node and fly connect to it
        conf.insert_json5("listen/endpoints", json.dumps([bus.nodes.recorder]))
        conf.insert_json5("connect/endpoints", json.dumps([bus.nodes.flight, bus.nodes.simulator]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        ring = bus.keyring_path
        self.node_keys = {n: read_key(key_path(ring, n)) for n in (SIM, REC)}
        self.wrong_key = secrets.token_bytes(32)
        self.captured: dict[str, bytes] = {}
        self.state = None
        self.sent: dict[tuple[str, str], int] = {}
        self._lock = threading.Lock()
        for k in ("255/190/COMMAND_LONG", "255/190/HEARTBEAT", "1/25/TANDEM_SIM_STATE",
                  "1/1/HIL_ACTUATOR_CONTROLS"):  # fmt: skip
            self.session.declare_subscriber(
                f"tandem/{k}", self._capture, allowed_origin=zenoh.Locality.REMOTE
            )
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _capture(self, sample) -> None:
        data = sample.payload.to_bytes()
        with self._lock:
            self.captured.setdefault(str(sample.key_expr), data)  # the first one: old by replay
            if str(sample.key_expr).endswith("TANDEM_SIM_STATE"):
                try:
                    self.state = Codec(*SIM).decode(data)
                except ValueError:
                    pass

    def _put(self, ident, msg, frame: bytes, variant: str) -> None:
        self.session.put(keys.key(*ident, msg.get_type(), EXCHANGE.get(msg.get_type())), frame)
        with self._lock:
            self.sent[(msg.get_type(), variant)] = self.sent.get((msg.get_type(), variant), 0) + 1

    def inject_once(self) -> None:
        with self._lock:
            state, captured = self.state, dict(self.captured)
        for _, msg in rogue_messages(state):
            me = natural_sender(msg)
            ts = now_timestamp()
            plain = Codec(*me).encode(msg)
            self._put(me, msg, plain, "unsigned")
            self._put(me, msg, sign_frame(plain, self.wrong_key, 0, ts), "wrong_key")
            other = REC if me == SIM else SIM  # another node's real key, claiming `me`
            self._put(me, msg, sign_frame(plain, self.node_keys[other], 0, ts), "other_key")
            foreign = Codec(*FOREIGN).encode(msg)
            self._put(FOREIGN, msg, sign_frame(foreign, self.wrong_key, 0, ts), "foreign")
            # the recorder's own real key, correctly signed, but outside the recorder's role
            if msg.get_type() != "HEARTBEAT" or msg.type == mav.MAV_TYPE_GCS:
                as_rec = sign_frame(Codec(*REC).encode(msg), self.node_keys[REC], 9, ts)
                self._put(REC, msg, as_rec, "role")
        for k, frame in captured.items():  # (the exchange's copies: back to its addressee)
            sysid, compid, name = keys.parse_key(k)
            self.session.put(keys.key(sysid, compid, name, EXCHANGE.get(name)), frame)
            with self._lock:
                self.sent[(name, "replayed")] = self.sent.get((name, "replayed"), 0) + 1

    def _run(self) -> None:
        while not self._stop.wait(0.025):
            self.inject_once()

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.session.close()


def node_drops(log: str) -> dict[tuple[str, str], int]:
    """{(key, reason): count} summed over a node's "bus ...: dropped {...}" log lines."""
    out: dict[tuple[str, str], int] = {}
    for m in re.finditer(r"bus \d+/\d+: dropped (\{.*\})", log):
        for k, n in ast.literal_eval(m.group(1)).items():
            out[k] = out.get(k, 0) + n
    return out


def fly_stack(tmp: Path, rogue: bool) -> dict:
    tmp.mkdir(parents=True, exist_ok=True)
    cfg = make_config_dir(tmp, **FRAME_LAYER)
    sim = Node("sim", ["tandem-sim", "--config", str(cfg)], tmp)
    fc = Node("fc", ["tandem-fc", "run", "--config", str(cfg)], tmp)
    tap = Tap(cfg, ["TANDEM_SIM_STATE", "HIL_ACTUATOR_CONTROLS", "TANDEM_CONTROLLER_STATUS",
                    "STATUSTEXT"])  # fmt: skip
    attacker = Rogue(cfg) if rogue else None
    out: dict = {}
    try:
        assert wait_heard(cfg, ("sim", "fc"), 60), f"not heard:\n{sim.log()}\n{fc.log()}"
        if attacker:
            attacker.start()
        fly = gcs(cfg, "fly", *FLY, "--json")
        out["fly"] = (fly.returncode, fly.stdout, fly.stderr)
        assert tap.wait_for(
            lambda: any(m.time_usec >= END_US for m in tap.of("TANDEM_SIM_STATE")), 30
        )
        time.sleep(0.3)
        out["trace"] = trace(tap, END_US)
        # GCS loss: fly's heartbeats stopped; the rogue keeps forging GCS heartbeats
        out["gcs_lost"] = tap.wait_for(
            lambda: any(GCS_LOST_TEXT in str(m.text) for m in tap.of("STATUSTEXT")), 15
        )
        time.sleep(1.2)  # one more housekeeping second: the drop log is written
        out["texts"] = [
            (m.get_srcSystem(), m.get_srcComponent(), str(m.text)) for m in tap.of("STATUSTEXT")
        ]
        out["tap_drops"] = tap.bus.drops
        out["failsafes"] = [m.failsafe for m in tap.of("TANDEM_CONTROLLER_STATUS")]
    finally:
        if attacker:
            out["sent"] = dict(attacker.sent)
            attacker.close()
        tap.close()
        out["codes"] = (sim.stop(), fc.stop())
        out["fc_drops"] = node_drops(fc.log_path.read_text(errors="replace"))
        out["sim_drops"] = node_drops(sim.log_path.read_text(errors="replace"))
    return out


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("security_stack")
    with ThreadPoolExecutor(2) as pool:
        clean = pool.submit(fly_stack, tmp / "clean", False)
        rogue = pool.submit(fly_stack, tmp / "rogue", True)
        return {"clean": clean.result(), "rogue": rogue.result()}


REASONS = {
    "unsigned": "unsigned",
    "wrong_key": "bad_signature",
    "other_key": "bad_signature",
    "foreign": "unknown_sender",
    "role": "role",
    "replayed": "replayed",
}


def test_every_rogue_input_is_refused_and_counted_by_its_receiver(flights):
    r = flights["rogue"]
    assert r["codes"] == (0, 0)
    sent = r["sent"]
    kinds = {name for name, _ in sent}
    assert {"COMMAND_LONG", "SET_POSITION_TARGET_LOCAL_NED", "TANDEM_SIM_STATE",
            "HIL_ACTUATOR_CONTROLS", "HEARTBEAT", "MISSION_COUNT"} <= kinds  # fmt: skip
    for (name, variant), n in sent.items():
        assert n > 0
        receiver = r["sim_drops"] if name == "HIL_ACTUATOR_CONTROLS" else r["fc_drops"]
        reason = REASONS[variant]
        sender = {"foreign": FOREIGN, "role": REC}.get(variant)
        if sender is None:
            sender = {"TANDEM_SIM_STATE": SIM, "HIL_ACTUATOR_CONTROLS": FC}.get(name, GCS)
        if variant == "replayed" and name == "HIL_ACTUATOR_CONTROLS":
            continue  # the fc's own command replayed to the sim: checked below
        counted = receiver.get((keys.key(*sender, name, EXCHANGE.get(name)), reason), 0)
        assert counted > 0, (name, variant, reason, receiver)
    hil_key = keys.key(*FC, "HIL_ACTUATOR_CONTROLS", SIM)
    replayed_hil = r["sim_drops"].get((hil_key, "replayed"), 0)
    assert replayed_hil > 0, r["sim_drops"]
    # nothing got through: the fc and the sim dropped nothing else, the clean stack nothing
    for drops in (r["fc_drops"], r["sim_drops"]):
        assert {reason for _, reason in drops} <= set(REASONS.values())
    assert flights["clean"]["fc_drops"] == {} and flights["clean"]["sim_drops"] == {}


def test_the_attacked_flight_is_bit_identical_to_the_clean_one(flights):
    clean, rogue = flights["clean"], flights["rogue"]
    for f in (clean, rogue):
        code, stdout, stderr = f["fly"]
        assert code == 0, stderr
        assert summary_of(type("R", (), {"stdout": stdout})())["result"] == "completed"
    # a command per actuator period (the inner loop) over the traced 40 ticks
    assert len(clean["trace"]["HIL_ACTUATOR_CONTROLS"]) == 40 * load_timing().actuator_steps
    assert rogue["trace"] == clean["trace"]


def test_receivers_report_the_drops_by_statustext(flights):
    texts = [t for s, c, t in flights["rogue"]["texts"] if (s, c) == tuple(FC) and "dropped" in t]
    assert texts and texts[0].startswith("bus: ")
    assert not [t for _, _, t in flights["clean"]["texts"] if "dropped" in t]


def test_forged_gcs_heartbeats_do_not_hold_off_the_gcs_loss_failsafe(flights):
    for name in ("clean", "rogue"):
        f = flights[name]
        assert f["gcs_lost"], (name, f["texts"])
        assert any(fs & mav.TANDEM_FAILSAFE_GCS_LOST for fs in f["failsafes"])
        assert not any("GCS link back" in t for _, _, t in f["texts"]), f["texts"]
    sent = flights["rogue"]["sent"]
    assert sum(n for (name, _), n in sent.items() if name == "HEARTBEAT") > 100


def test_a_key_file_readable_by_others_is_refused_at_start(tmp_path):
    cfg = make_config_dir(tmp_path, **SECURE)
    loose = key_path(cfg / "keys", SIM)
    loose.chmod(0o644)
    sim = Node("sim", ["tandem-sim", "--config", str(cfg)], tmp_path)
    assert sim.proc.wait(timeout=60) == 2
    log = sim.log()
    assert str(loose) in log and "readable by others" in log and "chmod 600" in log
