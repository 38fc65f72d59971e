"""The simulator's sensor frames on the wire: HIGHRES_IMU, TANDEM_MOCAP, TANDEM_SENSOR_TICK.

The one encoder (simulator) and the one decoder (flight controller, recorder) of each.
:class:`ImuSample`, :class:`MocapFrame` and :class:`SensorTick` hold what the frames carry in
the internal frames: body FLU, world z up, SI, times in whole microseconds of sim time.

- **HIGHRES_IMU** (standard MAVLink): one sample of one quad's IMU, ``id`` = quad index 0/1,
  ``time_usec`` = the sample's sim time, acceleration and rates in the body **FRD** frame as
  MAVLink defines them (x as FLU, y and z negated: :func:`messages.frames.flu_to_frd`; a quad
  at rest reads zacc = -g), ``fields_updated`` = the six acc/gyro bits. Magnetometer,
  pressures and temperature are not simulated: 0, their bits clear.
- **TANDEM_MOCAP**: one motion-capture frame, every body at one capture instant
  (``time_usec``; delivered the latency later): positions world z up, attitudes body
  FLU -> world scalar-first, NaN and a cleared ``visible`` bit for a body not seen.
- **TANDEM_SENSOR_TICK**: the end of a batch of the frames above (counts since the previous
  tick); in lockstep the fc answers it (HIL_ACTUATOR_CONTROLS.time_usec = its time_usec).
  Published after its frames, but Zenoh orders per key only: :class:`SensorBatches` groups
  a receiver's frames by tick with the counts.

pymavlink is imported inside the encoders only: the dataclasses and decoders serve pure cores
(an estimator) too (decoders read attributes of whatever message object they are given).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from messages.frames import flu_to_frd, frd_to_flu

SENSOR_MESSAGES = ("HIGHRES_IMU", "TANDEM_MOCAP", "TANDEM_SENSOR_TICK")
"""What tandem-fc flies on instead of TANDEM_SIM_STATE with sensors: addressed to it."""

# HIGHRES_IMU_UPDATED_FLAGS: XACC | YACC | ZACC | XGYRO | YGYRO | ZGYRO (the fields sent)
IMU_FIELDS_UPDATED = 0x3F
VISIBLE_QUAD1, VISIBLE_QUAD2, VISIBLE_PAYLOAD = 1, 2, 4
MOCAP_BODIES = ("quad 1", "quad 2", "payload")


@dataclass(frozen=True)
class ImuSample:
    """One IMU sample of quad ``quad`` (0 or 1), body frame FLU."""

    time_us: int  # sim time of the sample, us
    quad: int  # 0 = quad 1, 1 = quad 2
    accel_flu: np.ndarray  # (3,) m/s^2, specific force (a quad at rest reads +g on z)
    gyro_flu: np.ndarray  # (3,) rad/s, body rates


@dataclass(frozen=True)
class MocapFrame:
    """One motion-capture frame: every tracked body at capture time ``time_us``."""

    time_us: int  # sim time of the capture, us (delivered its latency later)
    pos: np.ndarray  # (3, 3) m, world z up: rows quad 1, quad 2, payload marker (NaN: not seen)
    q: np.ndarray  # (2, 4) w, x, y, z body (FLU) -> world (z up) of quad 1, quad 2 (NaN: not seen)
    visible: np.ndarray  # (3,) bool: quad 1, quad 2, payload marker seen in this frame


@dataclass(frozen=True)
class SensorTick:
    """The end of one batch of sensor frames."""

    time_us: int  # sim time now: the instant the answering command refers to, us
    tick: int  # step index, as TANDEM_SIM_STATE's
    sim_status: int  # TANDEM_SIM_STATUS
    imu_count: int  # HIGHRES_IMU frames since the previous tick (both quads)
    mocap_count: int  # TANDEM_MOCAP frames since the previous tick


def encode_imu(s: ImuSample):
    """The HIGHRES_IMU message of ``s`` (body FRD on the wire)."""
    return encode_imus([s])[0]


def encode_imus(samples) -> list:
    """The HIGHRES_IMU messages of ImuSamples ``samples``, in order (one frame conversion for
    all: a lockstep step's 8 at once)."""
    from messages.dialect import mavlink as mav

    if not samples:
        return []
    acc = flu_to_frd(np.array([s.accel_flu for s in samples], dtype=float)).tolist()
    gyro = flu_to_frd(np.array([s.gyro_flu for s in samples], dtype=float)).tolist()
    return [
        mav.MAVLink_highres_imu_message(
            time_usec=int(s.time_us),
            xacc=a[0],
            yacc=a[1],
            zacc=a[2],
            xgyro=g[0],
            ygyro=g[1],
            zgyro=g[2],
            xmag=0.0,
            ymag=0.0,
            zmag=0.0,
            abs_pressure=0.0,
            diff_pressure=0.0,
            pressure_alt=0.0,
            temperature=0.0,
            fields_updated=IMU_FIELDS_UPDATED,
            id=int(s.quad),
        )
        for s, a, g in zip(samples, acc, gyro, strict=True)
    ]


def decode_imu(msg) -> ImuSample:
    """The sample of one decoded HIGHRES_IMU (FRD -> FLU); ``quad`` = its ``id``."""
    return ImuSample(
        time_us=int(msg.time_usec),
        quad=int(msg.id),
        accel_flu=frd_to_flu([msg.xacc, msg.yacc, msg.zacc]),
        gyro_flu=frd_to_flu([msg.xgyro, msg.ygyro, msg.zgyro]),
    )


def encode_mocap(f: MocapFrame):
    """The TANDEM_MOCAP message of ``f`` (a body not visible goes out as NaN)."""
    from messages.dialect import mavlink as mav

    visible = np.asarray(f.visible, dtype=bool)
    pos = np.array(f.pos, dtype=float).reshape(3, 3)
    q = np.array(f.q, dtype=float).reshape(2, 4)
    pos[~visible] = np.nan
    q[~visible[:2]] = np.nan
    bits = int(visible[0]) | int(visible[1]) << 1 | int(visible[2]) << 2
    return mav.MAVLink_tandem_mocap_message(
        time_usec=int(f.time_us), pos=pos.ravel().tolist(), q=q.ravel().tolist(), visible=bits
    )


def decode_mocap(msg) -> MocapFrame:
    """The frame of one decoded TANDEM_MOCAP (positions (3, 3), attitudes (2, 4))."""
    bits = int(msg.visible)
    return MocapFrame(
        time_us=int(msg.time_usec),
        pos=np.asarray(msg.pos, dtype=float).reshape(3, 3),
        q=np.asarray(msg.q, dtype=float).reshape(2, 4),
        visible=np.array([bool(bits & VISIBLE_QUAD1), bool(bits & VISIBLE_QUAD2),
                          bool(bits & VISIBLE_PAYLOAD)]),
    )  # fmt: skip


def encode_sensor_tick(t: SensorTick):
    """The TANDEM_SENSOR_TICK message of ``t`` (counts clipped to 255)."""
    from messages.dialect import mavlink as mav

    return mav.MAVLink_tandem_sensor_tick_message(
        time_usec=int(t.time_us),
        tick=int(t.tick),
        sim_status=int(t.sim_status),
        imu_count=min(int(t.imu_count), 255),
        mocap_count=min(int(t.mocap_count), 255),
    )


def decode_sensor_tick(msg) -> SensorTick:
    """The tick of one decoded TANDEM_SENSOR_TICK."""
    return SensorTick(
        time_us=int(msg.time_usec),
        tick=int(msg.tick),
        sim_status=int(msg.sim_status),
        imu_count=int(msg.imu_count),
        mocap_count=int(msg.mocap_count),
    )


class SensorBatches:
    """The sensor frames of each TANDEM_SENSOR_TICK, whatever order they arrive in.

    Zenoh orders frames per key only (messages/README.md): a tick can arrive before some of
    its HIGHRES_IMU or TANDEM_MOCAP frames. Within each key the order holds and nothing is
    lost on a healthy bus, so a tick's frames are the next ``imu_count`` IMU samples and the
    next ``mocap_count`` motion-capture frames of each stream. Feed every decoded item to
    :meth:`add`; :meth:`pop` gives the oldest tick once all its frames are in. Pure and not
    thread-safe (one lock in the caller, whose bus callbacks may run on several threads).
    """

    def __init__(self) -> None:
        self._imu: deque[ImuSample] = deque()
        self._mocap: deque[MocapFrame] = deque()
        self._ticks: deque[SensorTick] = deque()

    def add(self, item: ImuSample | MocapFrame | SensorTick) -> None:
        if isinstance(item, ImuSample):
            self._imu.append(item)
        elif isinstance(item, MocapFrame):
            self._mocap.append(item)
        else:
            self._ticks.append(item)

    def missing(self) -> tuple[int, int]:
        """(IMU samples, motion-capture frames) the oldest tick still waits for ((0, 0): none
        waits, or it is complete)."""
        if not self._ticks:
            return 0, 0
        t = self._ticks[0]
        return max(0, t.imu_count - len(self._imu)), max(0, t.mocap_count - len(self._mocap))

    def pop(
        self, force: bool = False
    ) -> tuple[SensorTick, list[ImuSample], list[MocapFrame]] | None:
        """(tick, its IMU samples in order, its motion-capture frames in order) of the oldest
        tick whose frames have all arrived; None while they have not (or no tick is in).
        ``force``: with whatever has arrived (the caller gave up waiting: frames were lost,
        and the next ticks' counts no longer line up: :meth:`clear` resynchronises)."""
        if not self._ticks or (self.missing() != (0, 0) and not force):
            return None
        t = self._ticks.popleft()
        imu = [self._imu.popleft() for _ in range(min(t.imu_count, len(self._imu)))]
        mocap = [self._mocap.popleft() for _ in range(min(t.mocap_count, len(self._mocap)))]
        return t, imu, mocap

    def clear(self) -> None:
        """Forget everything (a restarted simulator, a reset, frames lost)."""
        self._imu.clear()
        self._mocap.clear()
        self._ticks.clear()
