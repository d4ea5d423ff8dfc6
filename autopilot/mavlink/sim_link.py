"""The autopilot's end of the simulator link (HIL), as PX4's simulator_mavlink does it. Sans-IO.

    out = link.connected()      HEARTBEAT (once; PX4 sends exactly one here) and, when the state
                                source is `truth`, SET_MESSAGE_INTERVAL requests for the ground
                                truth: SIM_GROUND_TRUTH every step (this project's plant) and
                                HIL_STATE_QUATERNION at 200 Hz (others), the latter cancelled
                                as soon as SIM_GROUND_TRUTH arrives
    out = link.receive(data)    every sensor message into the flight core; each HIL_SENSOR with
                                id 0 sets the clock, runs one core step and is answered with
                                exactly one HIL_ACTUATOR_CONTROLS carrying the same time_usec

Sensor groups of HIL_SENSOR are used only when all their `fields_updated` bits are set (PX4's
rule: accel 0x7, gyro 0x38, mag 0x1C0, baro 0x1A00). Messages this link does not use are ignored.
Plants without an arm send no ARM_JOINT_STATE; the core then flies the quadrotor alone.
`joints=False` (the flight-controller role: the arm is the companion's) ignores joint readings
from every message, so the core flies the quadrotor alone whatever the plant sends.

Injected failures (`autopilot.failure_injection`) act here, as in PX4's simulator module: on the
sensor samples between decoding and the core, and on the commands between the core and
HIL_ACTUATOR_CONTROLS. `simulator()` names the plant from what it sends (the ULog's ver_hw).

This is the boundary: every sample is checked (`hil_checks`) before anything uses it, and one that
fails is dropped, counted in `core.incidents` (reported by STATUSTEXT, SYS_STATUS and the ULog) and
marks its sensor unhealthy. A handler that raises anyway is contained: the message is dropped and
reported, and the step still gets its answer. Non-finite commands never leave: a rotor or servo
channel that is not a finite number is sent as 0 (PX4 sends its disarmed value for NaN).

The clock is HIL_SENSOR's time_usec and never runs backwards. A sample at or before the last one is
answered but does not step (one stray frame, a duplicate). A clock that jumps (backwards, or more
than `MAX_GAP_US` forwards; after a reconnection, anything but a continuation within
`RECONNECT_GAP_US`) and then runs on from the new time for `CONFIRM_SAMPLES` samples is a new
simulator (a restart) or a sensor-time discontinuity: `on_discontinuity(old_us, new_us)` is called
(the vehicle re-initialises: disarmed, estimator reset) and the new time is adopted. A single
hostile frame with a wild time_usec therefore changes nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from mavlink_dialect import Codec, mavlink
from mavlink_dialect.simframes import SimFrames

from autopilot.core import FlightCore
from autopilot.failure_injection import FailureInjector
from autopilot.mavlink import hil_checks
from autopilot.topics import ActuatorOutputs

# The contract with the plant (tests/contract checks sitl/hil.py agrees).
ROTOR_CHANNELS = (0, 1, 2, 3)
JOINT_CHANNELS = (4, 5)
_UNUSED_CONTROLS = (0.0,) * 10  # channels 6-15
MODE_FLAG_ARMED = 128
MODE_FLAG_CUSTOM = 1
FLAG_LOCKSTEP = 1
_MODE_ARMED = MODE_FLAG_CUSTOM | MODE_FLAG_ARMED
HIL_STATE_INTERVAL_US = 5000

GROUP_ACCEL = 0b111
GROUP_GYRO = 0b111 << 3
GROUP_MAG = 0b111 << 6
GROUP_BARO = (1 << 9) | (1 << 11) | (1 << 12)
_GROUP_IMU = GROUP_ACCEL | GROUP_GYRO
# The per-step exchange, packed and parsed without pymavlink's message objects.
_FAST_IDS = (mavlink.MAVLINK_MSG_ID_HIL_SENSOR, mavlink.MAVLINK_MSG_ID_ODOMETRY, mavlink.MAVLINK_MSG_ID_HIL_GPS,
             mavlink.MAVLINK_MSG_ID_ARM_JOINT_STATE, mavlink.MAVLINK_MSG_ID_SIM_GROUND_TRUTH,
             mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS)
_HIL_SENSOR = mavlink.MAVLINK_MSG_ID_HIL_SENSOR
_MOCAP_TYPES = (mavlink.MAV_ESTIMATOR_TYPE_MOCAP, mavlink.MAV_ESTIMATOR_TYPE_VISION, mavlink.MAV_ESTIMATOR_TYPE_VIO)
MAX_GAP_US = 1_000_000  # a forward step larger than this within one connection is a discontinuity
RECONNECT_GAP_US = 100_000  # after a reconnection the clock must go on within this to be the same plant
CONFIRM_SAMPLES = 10  # samples running on from a new time before it is adopted (20 ms at 500 Hz)
_SAFE_OUT = ActuatorOutputs(0, (0.0, 0.0, 0.0, 0.0), (0.0, 0.0), False, False)  # rotors off, servos limp


@dataclass
class SimLinkStats:
    sensor_samples: int = 0
    actuator_replies: int = 0
    gps: int = 0
    mocap: int = 0
    joints: int = 0
    truth: int = 0
    ignored: int = 0
    nonprimary_imu: int = 0
    out_of_order: int = 0
    rejected: int = 0  # samples dropped at the boundary
    discontinuities: int = 0


class SimLink:
    def __init__(self, core: FlightCore, system_id: int = 1, component_id: int = 1,
                 on_step: Callable[[int, ActuatorOutputs], None] | None = None,
                 before_step: Callable[[int], None] | None = None, on_gps=None, joints: bool = True,
                 failures: FailureInjector | None = None, simulated: bool = True, defer_on_step: bool = False,
                 last_time_us: int | None = None, on_discontinuity: Callable[[int, int], None] | None = None):
        self.core = core
        self.incidents = core.incidents
        self.joints = joints
        self.failures = failures if failures is not None else FailureInjector(core.params)
        self.simulated = simulated  # False: a --sensors link (hardware), named so in simulator()
        self.codec = Codec(system_id, component_id)
        # With ground truth the encoder stream is redundant (SIM_GROUND_TRUTH carries the joints);
        # the plant's command acknowledgements need no action.
        ignored = {mavlink.MAVLINK_MSG_ID_COMMAND_ACK}
        if core.state_source == "truth" or not joints:
            ignored.add(mavlink.MAVLINK_MSG_ID_ARM_JOINT_STATE)
        self.codec.ignore_ids = frozenset(ignored)
        self.frames = SimFrames(self.codec, _FAST_IDS)
        self._pack_actuators = self.frames.packer(mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS)
        self.system_id = system_id
        self.tau_max_nm = core.params["AM_TAU_MAX_NM"]
        self.want_truth = core.state_source == "truth"
        self.on_step = on_step  # after each core step: (time_us, outputs), e.g. a recorder
        # defer_on_step: hold the on_step calls until run_deferred(), so the caller can send the
        # reply first and record while the simulator integrates (the next receive runs them anyway).
        self.defer_on_step = defer_on_step
        self._deferred: list[tuple[int, ActuatorOutputs]] = []
        self.before_step = before_step  # before each core step: (time_us), e.g. a target timeline
        self.on_gps = on_gps  # every HIL_GPS fix: (lat, lon, alt, vel_ned, eph_m, epv_m, fix_type, satellites)
        self.stats = SimLinkStats()
        # The clock: the last stepped sample time (from the previous connection, if there was one).
        self.time_us: int | None = last_time_us
        self._reconnected = last_time_us is not None
        self._candidate: tuple[int, int] | None = None  # (latest time, samples) of a new time base
        self.on_discontinuity = on_discontinuity
        self._truth_precise = False
        self._last_out = _SAFE_OUT
        self._pending: list[bytes] = []
        self.last_controls: list[float] = [0.0] * 16  # the last HIL_ACTUATOR_CONTROLS.controls sent
        self.peer: tuple[int, int] | None = None  # the plant's (sysid, compid)
        self._dialect_seen = False  # ARM_JOINT_STATE or SIM_GROUND_TRUTH: this project's plant
        self._handlers = {  # every message but HIL_SENSOR: (msg, sample time) -> None
            mavlink.MAVLINK_MSG_ID_HIL_GPS: self._hil_gps, mavlink.MAVLINK_MSG_ID_ODOMETRY: self._odometry,
            mavlink.MAVLINK_MSG_ID_ARM_JOINT_STATE: self._arm_joint_state,
            mavlink.MAVLINK_MSG_ID_SIM_GROUND_TRUTH: self._ground_truth,
            mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION: self._hil_state_quaternion,
        }

    def simulator(self) -> str:
        """What is on the other end, from what it sent (PX4 writes the board name as ver_hw):
        this project's MuJoCo plant speaks the arm dialect; jMAVSim uses component 51 and Gazebo
        Classic component 200 (px4_simulator_protocol.md)."""
        if not self.simulated:
            return "HIL_SENSORS" + (f"_{self.peer[0]}_{self.peer[1]}" if self.peer else "")
        if self._dialect_seen:
            return "SITL_MUJOCO_PELICAN_ARM"
        if self.peer is None:
            return "SITL_UNKNOWN"
        return {51: "SITL_JMAVSIM", 200: "SITL_GAZEBO_CLASSIC"}.get(self.peer[1], f"SITL_SIM_{self.peer[0]}_{self.peer[1]}")

    @property
    def bad_frames(self) -> int:
        return self.codec.bad_frames

    def connected(self) -> bytes:
        """What to send as soon as the simulator accepted the connection."""
        pack = self.codec.pack
        base = MODE_FLAG_CUSTOM | (MODE_FLAG_ARMED if self.core.armed else 0)
        out = [pack(mavlink.MAVLink_heartbeat_message(
            type=mavlink.MAV_TYPE_QUADROTOR, autopilot=mavlink.MAV_AUTOPILOT_PX4, base_mode=base,
            custom_mode=0, system_status=mavlink.MAV_STATE_ACTIVE if self.core.armed else mavlink.MAV_STATE_STANDBY,
            mavlink_version=3))]
        if self.want_truth:
            # Full-precision truth from plants that have it; HIL_STATE_QUATERNION (cm-level) from
            # the others (jMAVSim, Gazebo), stopped once SIM_GROUND_TRUTH shows up.
            out.append(self._set_interval(mavlink.MAVLINK_MSG_ID_SIM_GROUND_TRUTH, 1))  # every sensor step
            out.append(self._set_interval(mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, HIL_STATE_INTERVAL_US))
            # The truth replaces the encoders and the motion capture: ask the plant to stop them
            # (this project's plant honours it; others deny it, and the link ignores them anyway).
            out.append(self._set_interval(mavlink.MAVLINK_MSG_ID_ARM_JOINT_STATE, -1))
            out.append(self._set_interval(mavlink.MAVLINK_MSG_ID_ODOMETRY, -1))
        return b"".join(out)

    def _set_interval(self, msg_id: int, interval_us: int) -> bytes:
        return self.codec.pack(mavlink.MAVLink_command_long_message(
            target_system=0, target_component=0, command=mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            confirmation=0, param1=msg_id, param2=interval_us, param3=0, param4=0, param5=0, param6=0, param7=0))

    def run_deferred(self) -> None:
        """The on_step calls held back since the last time (defer_on_step)."""
        if self._deferred:
            steps, self._deferred = self._deferred, []
            for t, out in steps:
                self.on_step(t, out)

    def receive(self, data: bytes) -> bytes:
        if self._deferred:
            self.run_deferred()
        out = self._pending
        self._pending = []
        dispatch = self._dispatch
        for msg in self.frames.parse(data):
            try:
                reply = dispatch(msg)
            except Exception as e:  # a bug reached by some input: contained, reported, the message dropped
                self.incidents.contained(f"sim link {msg.get_type()}", e, self.time_us or 0)
                reply = self._actuators(int(self.time_us or 0), self._last_out) \
                    if msg.get_msgId() == _HIL_SENSOR else None
            if reply is not None:
                out.append(reply)
        return b"".join(out)

    def _reject(self, kind: str, reason: str, monitor=None) -> None:
        t = self.time_us or 0
        self.stats.rejected += 1
        self.incidents.reject(kind, reason, t)
        if monitor is not None:
            monitor.reject(t, reason)

    def _dispatch(self, msg) -> bytes | None:
        mid = msg.get_msgId()
        if self.peer is None:
            self.peer = (msg.get_srcSystem(), msg.get_srcComponent())
        if mid == _HIL_SENSOR:
            return self._hil_sensor(msg)
        handler = self._handlers.get(mid)
        if handler is None:
            self.stats.ignored += 1
        else:
            handler(msg, self.time_us if self.time_us is not None else 0)
        return None

    def _hil_gps(self, msg, t: int) -> None:
        bad = hil_checks.bad_gps(msg)
        if bad:
            self._reject("HIL_GPS", bad, self.core.sensors.gps)
            return
        fix = self.failures.gps(t, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3,
                                (msg.vn * 0.01, msg.ve * 0.01, msg.vd * 0.01))
        if fix is None:
            return
        lat, lon, alt, vel = fix[0], fix[1], fix[2], fix[3:]
        if msg.fix_type >= 3:
            self.stats.gps += 1
            self.core.on_gps(t, lat, lon, alt, vel)
        if self.on_gps is not None:
            self.on_gps(lat, lon, alt, vel, msg.eph * 0.01, msg.epv * 0.01, msg.fix_type, msg.satellites_visible)

    def _odometry(self, msg, t: int) -> None:
        if msg.estimator_type in _MOCAP_TYPES and msg.frame_id in (mavlink.MAV_FRAME_LOCAL_NED,
                                                                   mavlink.MAV_FRAME_LOCAL_FRD):
            bad = hil_checks.bad_odometry(msg)
            if bad:
                self._reject("ODOMETRY", bad, self.core.sensors.mocap)
                return
            self.stats.mocap += 1
            self.failures.mocap(self.core, t, (msg.x, msg.y, msg.z), tuple(msg.q))

    def _arm_joint_state(self, msg, t: int) -> None:
        self._dialect_seen = True
        if not self.want_truth and msg.joint_count >= 2:
            p, v = msg.position, msg.velocity
            q_rad, qdot_rad_s = (p[0], p[1]), (v[0], v[1])  # the pairs checked are the pairs handed on
            bad = hil_checks.bad_joints(q_rad, qdot_rad_s)
            if bad:
                self._reject("ARM_JOINT_STATE", bad, self.core.sensors.joints)
                return
            self.stats.joints += 1
            self.core.on_joints(t, q_rad, qdot_rad_s)

    def _ground_truth(self, msg, t: int) -> None:
        self._dialect_seen = True
        # the tuples the core keeps, built once and checked as they are handed on
        pos, vel, acc, q, omega = (tuple(msg.position), tuple(msg.velocity), tuple(msg.acceleration), tuple(msg.q),
                                   tuple(msg.angular_velocity))
        bad = hil_checks.bad_ground_truth_values(pos, vel, acc, q, omega)
        if bad:
            self._reject("SIM_GROUND_TRUTH", bad)
            return
        self.stats.truth += 1
        if not self._truth_precise:
            self._truth_precise = True
            self._pending.append(self._set_interval(mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, -1))
        core = self.core
        core.on_truth(t, pos, vel, acc, q, omega)
        if self.want_truth and self.joints:
            jq, jv = msg.joint_position, msg.joint_velocity
            q0, q1 = jq[0], jq[1]
            if math.isfinite(q0) and math.isfinite(q1):  # NaN: no arm
                jq, jv = (q0, q1), (jv[0], jv[1])
                bad = hil_checks.bad_joints(jq, jv)
                if bad:
                    self._reject("SIM_GROUND_TRUTH", bad, core.sensors.joints)
                else:
                    core.on_joints(t, jq, jv)

    def _hil_state_quaternion(self, msg, t: int) -> None:
        if not self._truth_precise:
            bad = hil_checks.bad_hil_state_quaternion(msg)
            if bad:
                self._reject("HIL_STATE_QUATERNION", bad)
                return
            self._coarse_truth(t, msg)

    def _coarse_truth(self, t: int, msg) -> None:
        """Ground truth from HIL_STATE_QUATERNION (jMAVSim, Gazebo): cm-level position."""
        if not hasattr(self, "_origin"):
            self._origin = (msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
        lat0, lon0, alt0 = self._origin
        r = 6_371_000.0
        n = math.radians(msg.lat * 1e-7 - lat0) * r
        e = math.radians(msg.lon * 1e-7 - lon0) * r * math.cos(math.radians(lat0))
        d = -(msg.alt * 1e-3 - alt0)
        self.stats.truth += 1
        self.core.on_truth(t, (n, e, d), (msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01), (0.0, 0.0, 0.0),
                           tuple(msg.attitude_quaternion), (msg.rollspeed, msg.pitchspeed, msg.yawspeed))

    def _clock(self, t: int) -> str:
        """What sample time `t` is: "step" (the clock goes on), "answer" (answer, do not step) or
        "restart" (a new time base, confirmed)."""
        last = self.time_us
        if last is None:
            return "step"
        gap = RECONNECT_GAP_US if self._reconnected else MAX_GAP_US
        if last < t <= last + gap:
            self._candidate = None
            self._reconnected = False
            return "step"
        cand = self._candidate
        if cand is not None and cand[0] < t <= cand[0] + MAX_GAP_US:
            n = cand[1] + 1
            if n >= CONFIRM_SAMPLES:
                self._candidate = None
                self._reconnected = False
                return "restart"
            self._candidate = (t, n)
        else:
            self._candidate = (t, 1)
            self.stats.out_of_order += 1
        return "answer"

    def _hil_sensor(self, msg) -> bytes | None:
        if msg.id != 0:
            self.stats.nonprimary_imu += 1
            return None
        t = int(msg.time_usec)
        if t <= 0 or t >= 1 << 62:
            self._reject("HIL_SENSOR", f"time_usec {t} not a valid time")
            return self._actuators(max(t, 0), self._last_out)
        clock = self._clock(t)
        if clock == "answer":  # a duplicate keeps the last commands; anything else gets the safe ones
            return self._actuators(t, self._last_out if t == self.time_us else _SAFE_OUT)
        if clock == "restart":
            old = self.time_us
            self.stats.discontinuities += 1
            self.time_us = t
            if self.on_discontinuity is not None:
                self.on_discontinuity(old, t)
            self._last_out = _SAFE_OUT
        self.time_us = t
        core = self.core
        f = msg.fields_updated
        failures = self.failures
        if f & _GROUP_IMU == _GROUP_IMU:
            acc, gyr = (msg.xacc, msg.yacc, msg.zacc), (msg.xgyro, msg.ygyro, msg.zgyro)
            bad = hil_checks.bad_accel_gyro(acc, gyr)
            if bad:
                self._reject("HIL_SENSOR", bad, core.sensors.imu)
            else:
                failures.imu(core, t, acc, gyr)
        if f & GROUP_MAG == GROUP_MAG:
            mag = (msg.xmag, msg.ymag, msg.zmag)
            bad = hil_checks.bad_mag_vector(mag)
            if bad:
                self._reject("HIL_SENSOR", bad, core.sensors.mag)
            else:
                failures.mag(core, t, mag)
        if f & GROUP_BARO == GROUP_BARO:
            bad = hil_checks.bad_baro(msg)
            if bad:
                self._reject("HIL_SENSOR", bad, core.sensors.baro)
            else:
                failures.baro(core, t, msg.abs_pressure, msg.temperature)
        self.stats.sensor_samples += 1
        if self.before_step is not None:
            self.before_step(t)
        out = core.step(t)
        self._last_out = out
        if self.on_step is not None:
            if self.defer_on_step:
                self._deferred.append((t, out))
            else:
                self.on_step(t, out)
        return self._actuators(t, out)

    def _actuators(self, t: int, out: ActuatorOutputs) -> bytes:
        rotor_cmd, joint_tau = self.failures.outputs(t, out.rotor_cmd, out.joint_tau_nm)
        # ROTOR_CHANNELS 0-3 and JOINT_CHANNELS 4, 5, unrolled (every lockstep step): rotors as
        # commanded (non-finite -> 0), servo torques as a fraction of AM_TAU_MAX_NM within -1..1.
        u0, u1, u2, u3 = rotor_cmd
        tau_max = self.tau_max_nm
        j0, j1 = joint_tau[0] / tau_max, joint_tau[1] / tau_max
        isfinite = math.isfinite
        controls = [u0 if isfinite(u0) else 0.0, u1 if isfinite(u1) else 0.0,
                    u2 if isfinite(u2) else 0.0, u3 if isfinite(u3) else 0.0,
                    (-1.0 if j0 < -1.0 else (1.0 if j0 > 1.0 else j0)) if isfinite(j0) else 0.0,
                    (-1.0 if j1 < -1.0 else (1.0 if j1 > 1.0 else j1)) if isfinite(j1) else 0.0, *_UNUSED_CONTROLS]
        self.last_controls = controls
        self.stats.actuator_replies += 1
        # positional, in the message's field order: time_usec, controls, mode, flags
        return self._pack_actuators(t, controls, _MODE_ARMED if out.armed else MODE_FLAG_CUSTOM, FLAG_LOCKSTEP)
