"""What the bridge knows of the vehicle from the bus, and when it heard it (pure: the caller
passes the monotonic clock in seconds).

The truth state (TANDEM_SIM_STATE: missions start from its payload), the pose clients see (the
truth, or the fc's TANDEM_ESTIMATE on sensors, as PX4 reports its EKF2's; counted per update so
each one is streamed once), and the fc's HEARTBEAT, ESTIMATOR_STATUS and FENCE_STATUS."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bridge import telemetry
from messages.dialect import mavlink as mav
from messages.state import SimStateArrays


@dataclass
class BusView:
    """The vehicle as last heard; ``*_rx_s`` are monotonic seconds, -inf before the first."""

    on_estimate: bool  # clients see the fc's estimate (timing.toml sensors = "simulated")
    stale_s: float  # a state or pose older than this is stale
    fc_lost_s: float  # an fc silent this long is lost
    state: SimStateArrays | None = None
    state_rx_s: float = -math.inf
    _pose: telemetry.FormationPose | None = field(default=None, repr=False)
    _pose_of: SimStateArrays | None = field(default=None, repr=False)  # pose not derived yet
    pose_std: np.ndarray | None = None  # (26,) the estimate's standard deviations (None: truth)
    pose_rx_s: float = -math.inf
    poses_rx: int = 0
    fc_heartbeat: Any = None  # the fc's last HEARTBEAT
    fc_rx_s: float = -math.inf
    fc_estimator_status: Any = None  # the fc's ESTIMATOR_STATUS (on sensors)
    fc_fence_status: Any = None  # the fc's last FENCE_STATUS
    # (3,) m world z up: home, the payload of the last parked (WAITING) state, as the fc's
    # (the start pose it lands at; the world origin before any)
    home_m: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def sim_state(self, state: SimStateArrays, now_s: float) -> None:
        """A TANDEM_SIM_STATE: the truth (and the pose, unless clients see the estimate)."""
        self.state, self.state_rx_s = state, now_s
        if state.sim_status == mav.TANDEM_SIM_STATUS_WAITING:
            self.home_m = np.array(state.payload_pos, float)
        if not self.on_estimate:  # its pose is derived when a stream first reads it
            self._pose, self._pose_of = None, state
            self.pose_rx_s = now_s
            self.poses_rx += 1

    def estimate(self, time_usec: int, x, std, now_s: float) -> None:
        """A TANDEM_ESTIMATE (26-state ``x`` and ``std``): the pose on sensors."""
        self.pose_std = np.asarray(std, float)
        self._new_pose(telemetry.estimate_pose(time_usec, x), now_s)

    def fc_heard(self, heartbeat, now_s: float) -> bool:
        """The fc's HEARTBEAT; True when it is heard again after ``fc_lost_s`` (or first)."""
        again = now_s - self.fc_rx_s > self.fc_lost_s
        self.fc_heartbeat, self.fc_rx_s = heartbeat, now_s
        return again

    def _new_pose(self, pose: telemetry.FormationPose, now_s: float) -> None:
        self._pose, self._pose_of, self.pose_rx_s = pose, None, now_s
        self.poses_rx += 1

    @property
    def pose(self) -> telemetry.FormationPose | None:
        """The pose clients see, last heard (None before any). A lockstep flight sends ~10x
        more states per second than streams read: each is derived only once read."""
        if self._pose_of is not None:
            self._pose, self._pose_of = telemetry.formation_pose(self._pose_of), None
        return self._pose

    def fc_alive(self, now_s: float) -> bool:
        return now_s - self.fc_rx_s <= self.fc_lost_s

    def state_fresh(self, now_s: float) -> bool:
        """A truth state and the pose clients see (the same, or the fc's estimate) are fresh."""
        return now_s - self.state_rx_s <= self.stale_s and now_s - self.pose_rx_s <= self.stale_s

    def state_within(self, age_s: float, now_s: float) -> bool:
        """A truth state no older than ``age_s``."""
        return self.state is not None and now_s - self.state_rx_s <= age_s

    def diverged(self) -> bool:
        return self.state is not None and self.state.sim_status == mav.TANDEM_SIM_STATUS_DIVERGED

    def live(self, now_s: float) -> bool:
        """Fresh, not diverged, and the fc heard."""
        return self.state_fresh(now_s) and self.state is not None and not self.diverged() and (
            self.fc_alive(now_s)
        )  # fmt: skip

    def payload_m(self) -> np.ndarray:
        """The true payload position, world z up, m (0 before any state)."""
        return np.zeros(3) if self.state is None else np.asarray(self.state.payload_pos)

    def vehicle_ns(self, now_s: float, now_ns: int) -> int:
        """The vehicle's clock (the simulator's time, advanced by the monotonic clock since its
        last state), ns; ``now_ns`` (the monotonic clock) before any state."""
        if self.state is None:
            return now_ns
        return round((self.state.time_s + now_s - self.state_rx_s) * 1e9)
