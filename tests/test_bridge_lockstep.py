"""tandem-mavlink with a lockstep stack flying on sensors: one stack (tandem-sim and tandem-fc
in lockstep with timing.toml ``sensors = "simulated"``, tandem-mavlink) on private bus and UDP
ports, a pymavlink ground station on the open GCS link. The vehicle a client sees is the fc's
estimate, as PX4 reports its EKF2's (issue 25's second pass, item 5).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from messages.config import free_local_ports
from tests.sil import Node, Tap, make_config_dir
from tests.test_bridge_clients import Client, _fly, _nav_items

pytestmark = pytest.mark.slow


class LockstepStack:
    def __init__(self, tmp: Path):
        self.cfg = make_config_dir(tmp, sensors="simulated")
        self.gcs_port, self.api_port, self.gcs_remote, self.api_remote = free_local_ports(4)
        common = ["--config", str(self.cfg), "--mode", "lockstep"]
        self.tap = Tap(self.cfg, ["TANDEM_ESTIMATE", "TANDEM_SIM_STATE", "ESTIMATOR_STATUS"])
        self.nodes = [
            Node("sim", ["tandem-sim", *common], tmp),
            Node("fc", ["tandem-fc", "run", *common], tmp),
            Node(
                "mavlink",
                [
                    "tandem-mavlink", *common,
                    "--gcs-port", str(self.gcs_port),
                    "--gcs-remote", f"127.0.0.1:{self.gcs_remote}",
                    "--api-port", str(self.api_port),
                    "--api-remote", f"127.0.0.1:{self.api_remote}",
                ],
                tmp,
            ),
        ]  # fmt: skip

    def logs(self) -> str:
        return "\n".join(f"--- {n.name}\n{n.log()[-3000:]}" for n in self.nodes)

    def stop(self) -> None:
        self.tap.close()
        for node in reversed(self.nodes):
            node.stop()


@pytest.fixture(scope="module")
def lockstep(tmp_path_factory):
    s = LockstepStack(tmp_path_factory.mktemp("bridge-lockstep"))
    try:
        c = Client(s.gcs_remote, heartbeat=False)  # waits for the vehicle's first HEARTBEAT
        c.close()
        assert c.first_heartbeat is not None, s.logs()
        yield s
    finally:
        s.stop()


def test_a_client_of_a_stack_on_sensors_sees_the_fc_estimate(lockstep):
    """Told the stack is paced, a pymavlink client flies a short mission: every
    LOCAL_POSITION_NED (each sent once) is the fc's TANDEM_ESTIMATE of its time, not the
    simulator's truth; ODOMETRY carries the estimate's variances, ESTIMATOR_STATUS is the fc's."""
    c = Client(lockstep.gcs_remote, heartbeat=False)
    M = c.M
    try:
        c.beating.set()  # connected from its first frame: the bridge asks for the pace then
        said = c.recv("STATUSTEXT", 10.0, lambda t: t.text.startswith("lockstep: paced at 1x"))
        assert said is not None, lockstep.logs()
        ack = c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=10.0)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, lockstep.logs()
        start = c.position()
        _fly(c, _nav_items(M, start, [(0.3, 0.0, 0.0)]))
        seen: dict[str, list] = {"LOCAL_POSITION_NED": [], "ODOMETRY": [], "ESTIMATOR_STATUS": []}
        while True:
            m = c.recv([*seen, "MISSION_CURRENT"], 10.0)
            assert m is not None, lockstep.logs()
            if m.get_type() in seen:
                seen[m.get_type()].append(m)
            elif m.mission_state == M.MISSION_STATE_COMPLETE:
                break
        assert c.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 3).result == M.MAV_RESULT_ACCEPTED
    finally:
        c.close()
    stamps = [p.time_boot_ms for p in seen["LOCAL_POSITION_NED"]]
    assert len(stamps) > 5 and len(stamps) == len(set(stamps)) and stamps == sorted(stamps)
    estimates = {e.time_usec // 1000: e for e in lockstep.tap.of("TANDEM_ESTIMATE")}
    truths = {t.time_usec // 1000: t for t in lockstep.tap.of("TANDEM_SIM_STATE")}
    off_truth = []
    for p in seen["LOCAL_POSITION_NED"]:
        x = estimates[p.time_boot_ms].x
        assert (p.x, p.y, p.z) == pytest.approx((x[0], -x[2], -x[4]), abs=1e-6)
        if p.time_boot_ms in truths:
            t = truths[p.time_boot_ms].payload_pos
            off_truth.append(float(np.linalg.norm([p.x - t[0], p.y + t[1], p.z + t[2]])))
    assert off_truth and 0 < max(off_truth) < 0.05, off_truth  # mocap noise, not the truth
    odo = seen["ODOMETRY"][-1]
    std = estimates[odo.time_usec // 1000].std
    assert odo.pose_covariance[0] == pytest.approx(std[0] ** 2, rel=1e-5)
    fc_status = {(s.time_usec, s.pos_horiz_accuracy) for s in lockstep.tap.of("ESTIMATOR_STATUS")}
    status = seen["ESTIMATOR_STATUS"][-1]
    assert (status.time_usec, status.pos_horiz_accuracy) in fc_status
    assert status.pos_horiz_accuracy > 0  # the truth's would be exact (0)
