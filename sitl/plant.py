"""The plant: MuJoCo physics of the Pelican with its arm, stepped in sensor-sized chunks.

One sensor step (default 2 ms, 500 Hz) is `physics_hz / imu_hz` physics steps (default 2 at
1 kHz). The cycle is the lockstep one PX4 simulators use:

    sample()   readings at the current time t (ideal values + sensor models, NED/FRD)
    apply(..)  actuator commands that hold over [t, t + step)
    advance()  integrate to t + step

Actuators: rotors 0..3 in PX4 quad-X order take a normalized command 0..1 (thrust = max thrust
times the command, through a first-order lag in the `realistic` preset); the two arm servos take
a joint torque in N m, clamped to the servo's limit.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

import mujoco
import numpy as np

from sitl.frames import vec_world_to_ned
from sitl.model.presets import (
    ARM_JOINTS,
    ROTOR_ACTUATORS,
    SERVO_ACTUATORS,
    VehiclePreset,
    build_model,
    get_preset,
)
from sitl.sensors import (
    BaroReading,
    GpsReading,
    ImuReading,
    JointReading,
    MagReading,
    MocapReading,
    SensorConfig,
    SensorSuite,
)

KEYFRAMES = ("hover", "ground")
# `Plant.sample_state()`'s flat tuple, NED/FRD: joints, then what HIL_STATE_QUATERNION carries
STATE_FIELDS = ("q1_rad", "q2_rad", "qdot1_rad_s", "qdot2_rad_s", "pos_n_m", "pos_e_m", "pos_d_m",
                "vel_n_m_s", "vel_e_m_s", "vel_d_m_s", "acc_n_m_s2", "acc_e_m_s2", "acc_d_m_s2",
                "q_w", "q_x", "q_y", "q_z", "omega_f_rad_s", "omega_r_rad_s", "omega_d_rad_s")


class Truth(NamedTuple):
    """Ground truth at the sample time, NED/FRD (what HIL_STATE_QUATERNION carries, and more)."""

    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    q_wxyz: tuple[float, float, float, float]  # body FRD -> NED
    omega_frd_rad_s: tuple[float, float, float]
    accel_ned_m_s2: tuple[float, float, float]  # kinematic acceleration of the body origin
    ee_pos_ned_m: tuple[float, float, float]
    ee_q_wxyz: tuple[float, float, float, float]  # end-effector frame -> NED
    q_rad: tuple[float, float]
    qdot_rad_s: tuple[float, float]


_new = tuple.__new__  # builds a NamedTuple without its Python-level constructor (every sensor step)


def _truth_of(s: tuple[float, ...], rest: tuple[float, ...]) -> Truth:
    """`Truth` of a `_state()` tuple `s` and the `_rest_struct` values `rest` of the same sample."""
    _, _, _, _, _, _, ex, ey, ez, ew, eqx, eqy, eqz = rest
    return _new(Truth, (s[4:7], s[7:10], s[13:17], s[17:20], s[10:13], (ex, -ey, -ez), (ew, eqx, -eqy, -eqz),
                        s[0:2], s[2:4]))  # (the end-effector's frames as in _state)


class PlantSample(NamedTuple):
    time_us: int
    imu: ImuReading
    mag: MagReading | None
    baro: BaroReading | None
    gps: GpsReading | None
    mocap: MocapReading | None
    joints: JointReading | None
    truth: Truth


class Plant:
    def __init__(
        self,
        preset: VehiclePreset | str = "paper",
        seed: int = 0,
        sensors: SensorConfig | None = None,
        physics_hz: int = 1000,
    ):
        self.preset = get_preset(preset) if isinstance(preset, str) else preset
        self.sensor_config = sensors or SensorConfig()
        rates = self.sensor_config.rates
        if physics_hz % rates.imu_hz:
            raise ValueError(f"physics rate {physics_hz} Hz is not a multiple of the IMU rate {rates.imu_hz} Hz")
        self._decim = {}
        for name in ("mag", "baro", "gps", "mocap", "joints"):
            hz = getattr(rates, f"{name}_hz")
            if hz <= 0 or rates.imu_hz % hz:
                raise ValueError(f"{name} rate {hz} Hz must divide the IMU rate {rates.imu_hz} Hz")
            self._decim[name] = rates.imu_hz // hz
        # sample(): each slower sensor reports when the tick is a multiple of its decimation (0: never)
        cfg = self.sensor_config
        self._dec_mag, self._dec_baro, self._dec_joints = (self._decim[n] for n in ("mag", "baro", "joints"))
        self._dec_gps = self._decim["gps"] if cfg.gps_enabled else 0
        self._dec_mocap = self._decim["mocap"] if cfg.mocap_enabled else 0
        self.model = build_model(self.preset)
        self.model.opt.timestep = 1.0 / physics_hz
        self.data = mujoco.MjData(self.model)
        self._ctrl = memoryview(self.data.ctrl)
        self._sensordata = memoryview(self.data.sensordata)  # (a memoryview reads faster than the array)
        self.substeps = physics_hz // rates.imu_hz
        self.step_us = 1_000_000 // rates.imu_hz
        self.seed = seed
        m = self.model
        self._rotor_ids = [m.actuator(n).id for n in ROTOR_ACTUATORS]
        self._servo_ids = [m.actuator(n).id for n in SERVO_ACTUATORS]
        if self._rotor_ids != [0, 1, 2, 3] or self._servo_ids != [4, 5]:
            raise ValueError("model actuators must be rotor0..3 then servo1..2")
        self.servo_torque_max_nm = float(m.actuator_ctrlrange[4, 1])
        adr = {m.sensor(i).name: int(m.sensor_adr[i]) for i in range(m.nsensor)}
        self._a_accel = adr["accel"]
        self._a_gyro = adr["gyro"]
        self._a_mag = adr["mag"]
        self._a_pos = adr["body_pos"]
        self._a_quat = adr["body_quat"]
        self._a_vel = adr["body_linvel"]
        self._a_eepos = adr["ee_pos"]
        self._a_eequat = adr["ee_quat"]
        self._a_q = (adr["q1"], adr["q2"])
        self._a_qd = (adr["qd1"], adr["qd2"])
        self._state_struct = self._state_reader()
        # the rest of a sample: the raw accelerometer (the IMU's specific force), the magnetometer
        # and the end-effector pose, in one unpack_from (pad bytes skip what _state reads)
        self._rest_struct = self._reader([("accel", self._a_accel, 3), ("mag", self._a_mag, 3),
                                          ("ee_pos", self._a_eepos, 3), ("ee_quat", self._a_eequat, 4)])
        self._joint_qpos = [int(m.jnt_qposadr[m.joint(j).id]) for j in ARM_JOINTS]
        self._joint_ids = [m.joint(j).id for j in ARM_JOINTS]
        self._locks: dict[int, object] = {}  # jammed joints (faults): index -> its own range, to restore
        self.payload_kg = 0.0
        self.wind_force_ned_n = (0.0, 0.0, 0.0)
        self._g = -float(m.opt.gravity[2])
        self.total_mass_kg = float(m.body_subtreemass[m.body("pelican").id])
        self.reset("hover")

    # -- lifecycle ------------------------------------------------------------------------------
    def reset(self, keyframe: str = "hover", seed: int | None = None) -> None:
        if keyframe not in KEYFRAMES:
            raise ValueError(f"unknown keyframe {keyframe!r} (choose from {', '.join(KEYFRAMES)})")
        if seed is not None:
            self.seed = seed
        m, d = self.model, self.data
        mujoco.mj_resetDataKeyframe(m, d, m.key(keyframe).id)
        for j in list(self._locks):
            self.lock_joint(j, None)
        self.wind_force_ned_n = (0.0, 0.0, 0.0)
        if keyframe == "hover":
            d.ctrl[:] = self.hover_trim()
        if m.na:
            d.act[:] = d.ctrl[: m.na]
        self.sensors = SensorSuite(self.sensor_config, self.seed)
        self._tick = 0
        mujoco.mj_forward(m, d)
        self._forwarded = False  # keyframe state, not yet a sample

    @property
    def time_us(self) -> int:
        return self._tick * self.step_us

    def hover_trim(self) -> np.ndarray:
        """Controls that hold the current pose still: servos hold the arm, rotors carry the weight
        and cancel the arm's gravity moment about the body origin (yaw moment zero)."""
        m, d = self.model, self.data
        mujoco.mj_forward(m, d)
        body = m.body("pelican").id
        R = d.xmat[body].reshape(3, 3)
        com_b = R.T @ (d.subtree_com[body] - d.xpos[body])
        weight_b = R.T @ np.array([0.0, 0.0, -self._g * self.total_mass_kg])
        need = -np.cross(com_b, weight_b)  # torque the rotors must supply
        A = np.zeros((4, 4))
        for j, aid in enumerate(self._rotor_ids):
            site = m.actuator_trnid[aid, 0]
            r = m.site_pos[site]
            gear = m.actuator_gear[aid]
            f = np.array([0.0, 0.0, gear[2]]) * m.actuator_gainprm[aid, 0]
            t = np.cross(r, f) + np.array([0.0, 0.0, gear[5]]) * m.actuator_gainprm[aid, 0]
            A[:, j] = [f[2], t[0], t[1], t[2]]
        u = np.linalg.solve(A, [-weight_b[2], need[0], need[1], need[2]])
        ctrl = np.zeros(m.nu)
        ctrl[:4] = u
        dofs = [int(m.jnt_dofadr[m.joint(j).id]) for j in ARM_JOINTS]
        ctrl[4:6] = d.qfrc_bias[dofs]
        return ctrl

    # -- lockstep cycle -------------------------------------------------------------------------
    def apply(self, rotor_cmd, servo_torque_nm) -> None:
        """Hold these commands until the next sample. NaN or out-of-range values are clamped."""
        lim = self.servo_torque_max_nm
        u0, u1, u2, u3 = rotor_cmd[0], rotor_cmd[1], rotor_cmd[2], rotor_cmd[3]
        t0, t1 = servo_torque_nm[0], servo_torque_nm[1]
        c = self._ctrl  # element stores into a memoryview of data.ctrl: cheaper than a numpy slice store
        c[0] = 0.0 if not (u0 > 0.0) else (1.0 if u0 > 1.0 else u0)
        c[1] = 0.0 if not (u1 > 0.0) else (1.0 if u1 > 1.0 else u1)
        c[2] = 0.0 if not (u2 > 0.0) else (1.0 if u2 > 1.0 else u2)
        c[3] = 0.0 if not (u3 > 0.0) else (1.0 if u3 > 1.0 else u3)
        c[4] = 0.0 if t0 != t0 else (lim if t0 > lim else (-lim if t0 < -lim else t0))
        c[5] = 0.0 if t1 != t1 else (lim if t1 > lim else (-lim if t1 < -lim else t1))

    def advance(self) -> None:
        """Integrate one sensor step. Right after a sample (mj_forward at this state) the first
        physics step needs only its second half (mj_step2: actuation with the new commands,
        acceleration, integration): the position and velocity stages would repeat the sample's."""
        m, d = self.model, self.data
        n = self.substeps
        if self._forwarded:
            mujoco.mj_step2(m, d)
            n -= 1
            self._forwarded = False
        if n:
            mujoco.mj_step(m, d, n)
        self._tick += 1

    def lock_joint(self, joint: int, q_rad: float | None) -> None:
        """A jammed servo gearbox (`sitl.faults`): arm joint `joint` (0 or 1) can no longer move from
        `q_rad` (its joint limits closed around it: a constraint the solver holds, whatever the
        torque); None frees it again."""
        m = self.model
        jid = self._joint_ids[joint]
        if q_rad is None:
            if joint in self._locks:
                m.jnt_range[jid] = self._locks.pop(joint)
        else:
            self._locks.setdefault(joint, m.jnt_range[jid].copy())
            m.jnt_range[jid] = (q_rad - 1e-4, q_rad + 1e-4)

    def truth(self, state: tuple[float, ...] | None = None) -> Truth:
        """Ground truth of the state the last `sample()` (or reset) computed; `state` is that
        sample's `sample_state()` if the caller has it (it is not computed again)."""
        return self._truth(state)

    def _state_reader(self) -> struct.Struct:
        """One `unpack_from` of the sensor buffer that picks accel, gyro, body pose and velocity and
        the joints out of it in one call (pad bytes skip the rest): `_state` runs every sensor step."""
        return self._reader([("accel", self._a_accel, 3), ("gyro", self._a_gyro, 3), ("body_pos", self._a_pos, 3),
                             ("body_quat", self._a_quat, 4), ("body_linvel", self._a_vel, 3), ("q1", self._a_q[0], 1),
                             ("q2", self._a_q[1], 1), ("qd1", self._a_qd[0], 1), ("qd2", self._a_qd[1], 1)])

    @staticmethod
    def _reader(fields: list[tuple[str, int, int]]) -> struct.Struct:
        """A struct that reads the sensors `fields` ((name, address, size), in buffer order) out of
        the sensor buffer in one `unpack_from`, pad bytes over the sensors between them."""
        fmt, at = "=", 0
        for _, adr, n in fields:
            if adr < at:
                raise ValueError("model sensors must come in the order " + ", ".join(f[0] for f in fields))
            fmt += f"{(adr - at) * 8}x{n}d"
            at = adr + n
        return struct.Struct(fmt)

    def _state(self) -> tuple[float, ...]:
        """The body and joint state of `STATE_FIELDS` from the sensor data, NED/FRD, flat."""
        (fx, fy, fz, gx, gy, gz, px, py, pz, qw, qx, qy, qz, vx, vy, vz, j1, j2, jd1, jd2) = \
            self._state_struct.unpack_from(self._sensordata)
        # specific force (body FLU) -> world acceleration: a = R f + g (each product once)
        xx, yy, zz, xy, wz, xz, wy, yz, wx = qx * qx, qy * qy, qz * qz, qx * qy, qw * qz, qx * qz, qw * qy, qy * qz, qw * qx
        ax = (1 - 2 * (yy + zz)) * fx + 2 * (xy - wz) * fy + 2 * (xz + wy) * fz
        ay = 2 * (xy + wz) * fx + (1 - 2 * (xx + zz)) * fy + 2 * (yz - wx) * fz
        az = 2 * (xz - wy) * fx + 2 * (yz + wx) * fy + (1 - 2 * (xx + yy)) * fz - self._g
        # MuJoCo world/FLU -> NED/FRD (sitl.frames: C = diag(1, -1, -1), q -> (w, x, -y, -z)), inlined
        return (j1, j2, jd1, jd2, px, -py, -pz, vx, -vy, -vz, ax, -ay, -az, qw, qx, -qy, -qz, gx, -gy, -gz)

    def _truth(self, s: tuple[float, ...] | None = None) -> Truth:
        """`Truth` of the current sensor data; `s` is its `_state()` if the caller has it already."""
        if s is None:
            s = self._state()
        return _truth_of(s, self._rest_struct.unpack_from(self._sensordata))

    def sample_truth(self) -> Truth:
        """Ground truth at the current time without the sensor models (and without drawing from
        their random streams): for a flight stack that takes the truth as its state."""
        mujoco.mj_forward(self.model, self.data)
        self._forwarded = True
        return self._truth()

    def sample_state(self) -> tuple[float, ...]:
        """`sample_truth` without building a `Truth`: the flat `STATE_FIELDS` tuple, what a flight
        stack that takes the truth as its state reads every sensor step (`truth()` gives the rest
        of this same state)."""
        mujoco.mj_forward(self.model, self.data)
        self._forwarded = True
        return self._state()

    def sample(self) -> PlantSample:
        """Sensor readings at the current time; slower sensors report on their own ticks."""
        mujoco.mj_forward(self.model, self.data)
        self._forwarded = True
        rest = self._rest_struct.unpack_from(self._sensordata)
        truth = _truth_of(self._state(), rest)
        s = self.sensors
        k = self._tick
        # raw accelerometer and magnetometer, body FLU -> FRD (sitl.frames), inlined
        imu = s.imu((rest[0], -rest[1], -rest[2]), truth[3])
        mag = s.mag((rest[3], -rest[4], -rest[5])) if k % self._dec_mag == 0 else None
        baro = s.baro(self.sensor_config.home_alt_m - truth[0][2]) if k % self._dec_baro == 0 else None
        dg, dm = self._dec_gps, self._dec_mocap
        gps = s.gps(truth[0], truth[1]) if dg and k % dg == 0 else None
        mocap = s.mocap(truth[0], truth[2]) if dm and k % dm == 0 else None
        joints = s.joints(truth[7], truth[8]) if k % self._dec_joints == 0 else None
        return _new(PlantSample, (k * self.step_us, imu, mag, baro, gps, mocap, joints, truth))

    # -- disturbances ---------------------------------------------------------------------------
    def set_payload_mass(self, mass_kg: float) -> None:
        """A point mass at the end-effector (grasped object), modelled as a weight on the last link."""
        m = self.model
        link = m.body("link2").id
        base = getattr(self, "_link2_mass0", None)
        if base is None:
            self._link2_mass0 = base = (float(m.body_mass[link]), m.body_ipos[link].copy())
        mass0, ipos0 = base
        ee_x = float(m.site_pos[m.site("ee").id][0])
        self.payload_kg = float(mass_kg)
        total = mass0 + mass_kg
        m.body_mass[link] = total
        m.body_ipos[link] = (ipos0 * mass0 + np.array([ee_x, 0.0, 0.0]) * mass_kg) / total
        # mj_setConst works in the data at qpos0: keep the state (a payload dropped in flight)
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        state = np.empty(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, self.data, state, spec)
        mujoco.mj_setConst(m, self.data)
        mujoco.mj_setState(m, self.data, state, spec)
        self._forwarded = False
        self.total_mass_kg = float(m.body_subtreemass[m.body("pelican").id])

    def set_wind_force(self, force_ned_n) -> None:
        """A constant external force on the body origin (steady wind), NED newtons."""
        self.wind_force_ned_n = tuple(float(f) for f in force_ned_n)
        fw = vec_world_to_ned(force_ned_n)
        self.data.xfrc_applied[self.model.body("pelican").id, :3] = fw

