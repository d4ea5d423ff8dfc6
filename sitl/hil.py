"""The plant's end of the PX4 simulator MAVLink API, sans-IO.

`PlantLink.sample_bytes(sample)` encodes one sensor step; `PlantLink.receive(data)` decodes what
the flight stack sent and returns its actuator commands. No sockets and no clocks here: the
server (`sitl/server.py`) moves the bytes and owns the lockstep waiting.

Per sensor step the plant sends, in this order (so a flight stack has every reading of the step
when HIL_SENSOR, the clock, arrives):
  ODOMETRY (motion capture, 100 Hz; MAV_ESTIMATOR_TYPE_MOCAP, NED / body FRD)
  HIL_GPS (10 Hz; degE7, mm AMSL, cm/s NED, eph/epv as accuracy in cm as PX4 reads them)
  ARM_JOINT_STATE (dialect, encoder readings)
  (each of these three can be turned off by SET_MESSAGE_INTERVAL -1 and on again by 0, the
  sensor's own rate: a flight stack that takes the ground truth as its state needs none of them)
  HIL_STATE_QUATERNION / SIM_GROUND_TRUTH (only at the intervals a SET_MESSAGE_INTERVAL asked for)
  HIL_SENSOR (id 0, time_usec = the clock; `fields_updated` sets whole groups: accel and gyro
  every step, mag when sampled, baro as bits 9 + 11 + 12 together)

Actuators (HIL_ACTUATOR_CONTROLS): controls[0..3] rotors 0..1 in PX4 quad-X order, controls[4..5]
arm joint torques normalised to the servo limit (-1..1); `mode` bit 128 = armed; `flags` bit 0 =
lockstep. Disarmed, the rotors get nothing (as Gazebo's disarmed zero) but the arm's servos still take
their torques: they are powered with the autopilot, not with the rotors, and hold the arm where it is
(a real servo does not go limp when the motors are disarmed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

from mavlink_dialect import Codec, mavlink
from mavlink_dialect.simframes import SimFrames

from sitl.plant import PlantSample
from sitl.sensors import ned_to_lat_lon

# The contract with the flight stack (tests/contract checks the autopilot agrees).
ROTOR_CHANNELS = (0, 1, 2, 3)
JOINT_CHANNELS = (4, 5)
MODE_FLAG_ARMED = 128
FLAG_LOCKSTEP = 1
HIL_TIME_ORIGIN_US = 1_000_000  # plant time 0 is sent as 1 s: PX4 treats time 0 as invalid
SIM_COMPONENT_ID = 200  # Gazebo's simulator component

FIELDS_ACCEL = 0b111
FIELDS_GYRO = 0b111 << 3
FIELDS_MAG = 0b111 << 6
FIELDS_BARO = (1 << 9) | (1 << 11) | (1 << 12)  # abs pressure, pressure alt, temperature

G_M_S2 = 9.80665
_NAN = math.nan
_new = tuple.__new__
_NAN4 = (math.nan,) * 4
_ID_ODOMETRY, _ID_GPS, _ID_JOINTS = (mavlink.MAVLINK_MSG_ID_ODOMETRY, mavlink.MAVLINK_MSG_ID_HIL_GPS,
                                     mavlink.MAVLINK_MSG_ID_ARM_JOINT_STATE)
_SENSOR_STREAMS = (_ID_ODOMETRY, _ID_GPS, _ID_JOINTS)
_ID_ACTUATORS = mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
_ID_HIL_STATE, _ID_GROUND_TRUTH = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, mavlink.MAVLINK_MSG_ID_SIM_GROUND_TRUTH
# Every message of the per-step exchange goes through SimFrames (mavlink_dialect/simframes.py).
_FAST_IDS = (*_SENSOR_STREAMS, mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, mavlink.MAVLINK_MSG_ID_SIM_GROUND_TRUTH,
             mavlink.MAVLINK_MSG_ID_HIL_SENSOR, mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS)
_MOCAP_POSE_COV = tuple(1e-6 if i in (0, 6, 11) else (7.6e-5 if i in (15, 18, 20) else 0.0) for i in range(21))
_NAN_COV = (math.nan,) + (0.0,) * 20


class ActuatorCommand(NamedTuple):
    time_usec: int
    rotor_cmd: tuple[float, float, float, float]
    joint_tau_nm: tuple[float, float]
    armed: bool
    lockstep: bool


def decode_actuators(msg, servo_torque_max_nm: float) -> ActuatorCommand:
    """Rotors 0..1 (0 when disarmed), servo torques -1..1 of full scale; NaN -> 0 (rotor) or no torque.
    Unrolled over ROTOR_CHANNELS (0-3) and JOINT_CHANNELS (4, 5): this runs every lockstep step."""
    c = msg.controls
    armed = (msg.mode & MODE_FLAG_ARMED) != 0
    if armed:
        u0, u1, u2, u3 = c[0], c[1], c[2], c[3]
        rotors = (0.0 if not u0 > 0.0 else (1.0 if u0 > 1.0 else u0), 0.0 if not u1 > 0.0 else (1.0 if u1 > 1.0 else u1),
                  0.0 if not u2 > 0.0 else (1.0 if u2 > 1.0 else u2), 0.0 if not u3 > 0.0 else (1.0 if u3 > 1.0 else u3))
    else:
        rotors = (0.0, 0.0, 0.0, 0.0)
    t0, t1 = c[4], c[5]
    tau = ((-1.0 if t0 < -1.0 else (1.0 if t0 > 1.0 else t0)) * servo_torque_max_nm if t0 == t0 else 0.0,
           (-1.0 if t1 < -1.0 else (1.0 if t1 > 1.0 else t1)) * servo_torque_max_nm if t1 == t1 else 0.0)
    # (tuple.__new__: a NamedTuple's own constructor is a Python call)
    return _new(ActuatorCommand, (msg.time_usec, rotors, tau, armed, (msg.flags & FLAG_LOCKSTEP) != 0))


@dataclass
class LinkStats:
    actuator_msgs: int = 0
    stale_actuator_msgs: int = 0
    heartbeats: int = 0
    commands: int = 0
    ignored_msgs: int = 0


@dataclass
class PlantLink:
    servo_torque_max_nm: float
    step_us: int
    gps_epoch_us: int = 0  # UTC epoch at plant time 0, for HIL_GPS.time_usec
    home: tuple[float, float, float] = (47.397742, 8.545594, 488.0)  # lat, lon deg, alt m AMSL
    stats: LinkStats = field(default_factory=LinkStats)

    def __post_init__(self) -> None:
        self.bad_frames_before = 0
        self.codec = Codec(1, SIM_COMPONENT_ID)
        self.new_connection()

    @property
    def bad_frames(self) -> int:
        """Garbage, truncated or corrupt frames skipped, over every connection."""
        return self.bad_frames_before + self.codec.bad_frames

    def new_connection(self) -> None:
        """A fresh client: forget its requests, its partial frames and whether it ever answered."""
        self.bad_frames_before += self.codec.bad_frames
        self.codec = Codec(1, SIM_COMPONENT_ID)
        self.frames = SimFrames(self.codec, _FAST_IDS)
        self._pack = {i: self.frames.packer(i) for i in _FAST_IDS if i != mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS}
        self._pack_sensor = self._pack[mavlink.MAVLINK_MSG_ID_HIL_SENSOR]
        self.sensor_streams_off: set[int] = set()
        self.intervals_us: dict[int, int] = {}
        self._next_due_us: dict[int, int] = {}
        self.got_first_actuator = False
        self.last_sample_time_usec = 0
        self.client_sysid: int | None = None
        self._outbox: list[bytes] = []
        self._tick = 0

    # -- outgoing -----------------------------------------------------------------------------
    def _due(self, msg_id: int, t_us: int) -> bool:
        """Requested streams keep their mean interval exactly (5000 us on 2000 us steps: 2, 3, 2, 3...)."""
        iv = self.intervals_us.get(msg_id)
        if iv is None or iv < 0:
            return False
        due = self._next_due_us.get(msg_id, t_us)
        if t_us < due:
            return False
        self._next_due_us[msg_id] = due + max(iv, 1)
        return True

    def sample_bytes(self, s: PlantSample) -> bytes:
        # The packers take their fields positionally, in pymavlink's declared order (the field
        # names in the comments): keyword calls cost more than the packing itself, every step.
        t = s.time_us + HIL_TIME_ORIGIN_US
        pk = self._pack
        off = self.sensor_streams_off
        out = []
        if s.mocap is not None and _ID_ODOMETRY not in off:
            (x, y, z), q = s.mocap
            # time_usec, frame_id, child_frame_id, x, y, z, q, vx, vy, vz, rollspeed, pitchspeed, yawspeed,
            # pose_covariance, velocity_covariance, reset_counter, estimator_type, quality
            out.append(pk[_ID_ODOMETRY](t, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, x, y, z, q,
                                        _NAN, _NAN, _NAN, _NAN, _NAN, _NAN, _MOCAP_POSE_COV, _NAN_COV, 0,
                                        mavlink.MAV_ESTIMATOR_TYPE_MOCAP, 100))
        if s.gps is not None and _ID_GPS not in off:
            g = s.gps
            vn, ve, vd = g.vel_ned_m_s
            speed = math.hypot(vn, ve)
            cog = int(round(math.degrees(math.atan2(ve, vn)) * 100)) % 36000 if speed > 0.05 else 65535
            # time_usec, fix_type, lat, lon, alt, eph, epv, vel, vn, ve, vd, cog, satellites_visible, id, yaw
            out.append(pk[_ID_GPS](
                self.gps_epoch_us + s.time_us, g.fix_type, int(round(g.lat_deg * 1e7)), int(round(g.lon_deg * 1e7)),
                int(round(g.alt_msl_m * 1000)), int(round(g.eph_m * 100)), int(round(g.epv_m * 100)),
                int(round(speed * 100)), int(round(vn * 100)), int(round(ve * 100)), int(round(vd * 100)), cog,
                g.satellites, 0, 0))
        if s.joints is not None and _ID_JOINTS not in off:
            (q1, q2), (qd1, qd2) = s.joints
            # time_usec, joint_count, position, velocity, effort
            out.append(pk[_ID_JOINTS](t, 2, (q1, q2, _NAN, _NAN), (qd1, qd2, _NAN, _NAN), _NAN4))
        tr = s.truth
        if self.intervals_us:  # ground truth streams: only once a SET_MESSAGE_INTERVAL asked for one
            if self._due(_ID_HIL_STATE, t):
                out.append(self._hil_state_quaternion(t, tr))
            if self._due(_ID_GROUND_TRUTH, t):
                (j1, j2), (jd1, jd2) = tr.q_rad, tr.qdot_rad_s
                # time_usec, position, velocity, acceleration, q, angular_velocity, joint_position, joint_velocity
                out.append(pk[_ID_GROUND_TRUTH](t, tr.pos_ned_m, tr.vel_ned_m_s, tr.accel_ned_m_s2, tr.q_wxyz,
                                                tr.omega_frd_rad_s, (j1, j2, _NAN, _NAN), (jd1, jd2, _NAN, _NAN)))
        (ax, ay, az), (wx, wy, wz) = s.imu
        mag, baro = s.mag, s.baro
        if mag is None:
            fields = FIELDS_ACCEL | FIELDS_GYRO
            mx = my = mz = 0.0
        else:
            fields = FIELDS_ACCEL | FIELDS_GYRO | FIELDS_MAG
            mx, my, mz = mag.mag_frd_gauss
        if baro is None:
            pressure = pressure_alt = temperature = 0.0
        else:
            fields |= FIELDS_BARO
            pressure, temperature, pressure_alt = baro
        # time_usec, xacc, yacc, zacc, xgyro, ygyro, zgyro, xmag, ymag, zmag, abs_pressure, diff_pressure,
        # pressure_alt, temperature, fields_updated, id
        out.append(self._pack_sensor(t, ax, ay, az, wx, wy, wz, mx, my, mz, pressure, 0.0, pressure_alt, temperature,
                                     fields, 0))
        self.last_sample_time_usec = t
        self._tick += 1
        return b"".join(out)

    def _hil_state_quaternion(self, t: int, tr) -> bytes:
        lat, lon = ned_to_lat_lon(tr.pos_ned_m[0], tr.pos_ned_m[1], self.home[0], self.home[1])
        # Accelerations as Gazebo sends them and PX4 reads them (it divides by 1000): the NED
        # kinematic acceleration in m/s^2 * 1000, not the spec's mG; int16 carries +-32.767 m/s^2,
        # so a harder impact (a crash) is sent saturated rather than failing the step.
        ax, ay, az = (max(-32.768, min(32.767, a)) for a in tr.accel_ned_m_s2)
        v = tr.vel_ned_m_s
        w = tr.omega_frd_rad_s
        speed = int(round(math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2) * 100))
        # time_usec, attitude_quaternion, rollspeed, pitchspeed, yawspeed, lat, lon, alt, vx, vy, vz,
        # ind_airspeed, true_airspeed, xacc, yacc, zacc
        return self._pack[_ID_HIL_STATE](
            t, tr.q_wxyz, w[0], w[1], w[2], int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round((self.home[2] - tr.pos_ned_m[2]) * 1000)), int(round(v[0] * 100)), int(round(v[1] * 100)),
            int(round(v[2] * 100)), speed, speed, int(round(ax * 1000)), int(round(ay * 1000)), int(round(az * 1000)))

    def take_outbox(self) -> bytes:
        if not self._outbox:  # (the common case: the server asks after every message it receives)
            return b""
        data, self._outbox = b"".join(self._outbox), []
        return data

    # -- incoming -----------------------------------------------------------------------------
    def receive(self, data: bytes) -> list[ActuatorCommand]:
        """Decode bytes from the flight stack; returns its actuator commands in arrival order.
        Command acknowledgements wait in the outbox (`take_outbox`)."""
        cmds = []
        for msg in self.frames.parse(data):
            mid = msg.get_msgId()
            if mid == _ID_ACTUATORS:
                cmd = decode_actuators(msg, self.servo_torque_max_nm)
                stats = self.stats
                stats.actuator_msgs += 1
                if cmd[0] != self.last_sample_time_usec:  # (time_usec)
                    stats.stale_actuator_msgs += 1
                self.got_first_actuator = True
                cmds.append(cmd)
            elif mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                self.stats.heartbeats += 1
                self.client_sysid = msg.get_srcSystem()
            elif mid == mavlink.MAVLINK_MSG_ID_COMMAND_LONG:
                self.stats.commands += 1
                self._handle_command(msg)
            else:
                self.stats.ignored_msgs += 1
        return cmds

    def _handle_command(self, msg) -> None:
        result = mavlink.MAV_RESULT_UNSUPPORTED
        if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval = msg.param1, msg.param2
            if msg_id in (mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, mavlink.MAVLINK_MSG_ID_SIM_GROUND_TRUTH) \
                    and interval == interval:
                self.intervals_us[int(msg_id)] = int(interval)
                self._next_due_us.pop(int(msg_id), None)
                result = mavlink.MAV_RESULT_ACCEPTED
            elif msg_id in _SENSOR_STREAMS and interval in (-1.0, 0.0):
                # sensor streams run at their sensor's rate: only off (-1) and back on (0, the default)
                if interval < 0:
                    self.sensor_streams_off.add(int(msg_id))
                else:
                    self.sensor_streams_off.discard(int(msg_id))
                result = mavlink.MAV_RESULT_ACCEPTED
            else:
                result = mavlink.MAV_RESULT_DENIED
        self._outbox.append(self.codec.pack(mavlink.MAVLink_command_ack_message(
            command=msg.command, result=result, target_system=msg.get_srcSystem(),
            target_component=msg.get_srcComponent())))
