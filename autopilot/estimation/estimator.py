"""Estimator shells: sensor samples in, `VehicleState` out, at the estimator rate.

`Estimator` fuses the IMU with motion capture (EST_AID = 0, the indoor lab default) or with GPS,
barometer and magnetometer (EST_AID = 1). `TruthSource` publishes ground truth instead; it is
simulation-only (the sim link refuses it on a link that is not a simulator).

IMU samples arriving between two estimator runs are averaged; slower measurements are applied
at the next run after they arrive.

Two stages, as EKF2 aligns before it aids: the attitude is aligned first (from the first motion
capture pose, or else from gravity and the magnetometer) and is published on its own
(`attitude()`) while there is no position aid, corrected by gravity and the magnetometer; the
position is initialised when its aid arrives (the first motion-capture pose, or the first GPS fix
with the barometer), and only then does `update` return a `VehicleState`. When motion capture
arrives after a gravity/magnetometer alignment, the attitude is reset onto it (EKF2's yaw reset
on external vision). `health(now_us)` is the honest status (`autopilot.estimation.health`).
"""

from __future__ import annotations

import math

from autopilot.estimation.aiding import (
    ATT_FAIL_US,
    BARO_TIMEOUT_US,
    EV_FAIL_US,
    EV_RESETS_IN_AIR,
    EV_TIMEOUT_US,
    GNSS_FAIL_US,
    GNSS_TIMEOUT_US,
    HGT_FAIL_US,
    MAG_TIMEOUT_US,
    SourceControl,
)
from autopilot.estimation.filters import AttitudeFilter, AxisKalman, rotate
from autopilot.estimation.health import (
    MISSING_AID,
    MISSING_BARO,
    MISSING_IMU,
    MISSING_MAG,
    AidSource,
    EstimatorHealth,
    innovation_test_ratio,
)
from autopilot.kinematics import quat_from_euler_zyx, quat_to_euler_zyx
from autopilot.params import ParamStore
from autopilot.topics import AttitudeEstimate, VehicleState

G_M_S2 = 9.80665
EARTH_RADIUS_M = 6_371_000.0
# WMM field at PX4's default home, gauss, NED (the magnetometer's reference direction).
MAG_NED_REF_GAUSS = (0.2137, 0.0112, 0.4295)
DRIFT_RESET_VEL_VAR = 0.25  # (m/s)^2: the velocity's variance after a drift reset (0.5 m/s, 1 sigma)


class Estimator:
    def __init__(self, params: ParamStore):
        self.aid = int(params["EST_AID"])
        self.att = AttitudeFilter(params["EST_GYR_NOISE"], params["EST_GB_RW"],
                                  att_var0_rad2=params["EST_MOCAP_ATT"] ** 2, bias_var0=params["EST_GB_INIT"] ** 2)
        self.r_mocap_att = params["EST_MOCAP_ATT"] ** 2
        self.r_grav = params["EST_GRAV_NOISE"] ** 2
        q_acc = params["EST_ACC_NOISE"]
        self.axes = (AxisKalman(q_acc), AxisKalman(q_acc), AxisKalman(q_acc))
        self.r_mocap = params["EST_MOCAP_NOISE"] ** 2
        self.r_gps = params["EST_GPS_NOISE"] ** 2
        self.r_gps_v = params["EST_GPSV_NOISE"] ** 2
        self.r_baro = params["EST_BARO_NOISE"] ** 2
        self.acc_lp_hz = params["EST_ACC_LP_HZ"]
        self.gates = {"ev_pos": params["EST_EVP_GATE"], "ev_att": params["EST_EVA_GATE"],
                      "gnss_pos": params["EST_GPS_P_GATE"], "gnss_vel": params["EST_GPS_V_GATE"],
                      "baro_hgt": params["EST_BARO_GATE"], "grav_mag": params["EST_HDG_GATE"]}
        g = self.gates
        self.ctl = {  # EKF2's control logic, one per aid source (`autopilot.estimation.aiding`)
            "ev_pos": SourceControl("ev_pos", g["ev_pos"], EV_TIMEOUT_US, EV_FAIL_US, EV_RESETS_IN_AIR),
            "ev_att": SourceControl("ev_att", g["ev_att"], EV_TIMEOUT_US, ATT_FAIL_US),
            "gnss_pos": SourceControl("gnss_pos", g["gnss_pos"], GNSS_TIMEOUT_US, GNSS_FAIL_US),
            "gnss_vel": SourceControl("gnss_vel", g["gnss_vel"], GNSS_TIMEOUT_US, GNSS_FAIL_US),
            "baro_hgt": SourceControl("baro_hgt", g["baro_hgt"], BARO_TIMEOUT_US, HGT_FAIL_US),
            "grav_mag": SourceControl("grav_mag", g["grav_mag"], MAG_TIMEOUT_US, ATT_FAIL_US),
        }
        self.noaid_us = int(round(params["EST_NOAID_TOUT"] * 1e6))
        self.in_air = False  # the vehicle's landed state (the core keeps it): EV resets are budgeted in the air
        self.initialized = False  # position initialised (a VehicleState is published)
        self.att_initialized = False  # attitude aligned (an AttitudeEstimate is published)
        self._sources: dict[str, tuple] = {}  # name -> (time_us, innovation, variance, fused)
        self._time_us = 0
        self._imu_us: int | None = None  # last update with IMU samples
        self._aid_us: int | None = None  # last update that fused (or reset onto) a horizontal position aid
        self._seen = set()  # inputs ever received: "imu", "mocap", "gps", "baro", "mag"
        self._attitude: tuple | None = None  # (time_us, q, yaw, pitch, roll, omega)
        self._health: tuple | None = None  # ((now_us, update time), EstimatorHealth) of the last call
        self._acc_sum = [0.0, 0.0, 0.0]
        self._gyro_sum = [0.0, 0.0, 0.0]
        self._n = 0
        self._last_accel = (0.0, 0.0, -G_M_S2)
        self._last_gyro = (0.0, 0.0, 0.0)
        self._mocap = None
        self._gps = None
        self._baro_alt_m = None
        self._mag = None
        self._home = None  # (lat, lon, alt) that GPS positions are measured from (the local frame's origin)
        self._baro_offset_m = None  # baro altitude at local height 0
        self._acc_f = (0.0, 0.0, 0.0)
        # Resets of the state onto a measurement, as EKF2 counts them (the controllers shift their
        # setpoints by the deltas: `take_resets`).
        self.pos_reset_counter = 0
        self.quat_reset_counter = 0
        self._reset_dpos = [0.0, 0.0, 0.0]
        self._reset_dyaw = 0.0
        self.events: list[str] = []  # what changed in the aiding, for the STATUSTEXTs (`take_events`)

    # -- inputs ------------------------------------------------------------------------------
    def on_imu(self, accel_frd, gyro_frd) -> None:
        s, g = self._acc_sum, self._gyro_sum
        s[0] += accel_frd[0]; s[1] += accel_frd[1]; s[2] += accel_frd[2]  # noqa: E702
        g[0] += gyro_frd[0]; g[1] += gyro_frd[1]; g[2] += gyro_frd[2]  # noqa: E702
        self._n += 1

    def on_mocap(self, pos_ned_m, q_wxyz) -> None:
        self._mocap = (pos_ned_m, q_wxyz)
        self._seen.add("mocap")

    def on_gps(self, lat_deg, lon_deg, alt_msl_m, vel_ned_m_s) -> None:
        self._gps = (lat_deg, lon_deg, alt_msl_m, vel_ned_m_s)
        self._seen.add("gps")

    def on_baro(self, pressure_hpa: float) -> None:
        self._baro_alt_m = baro_altitude_m(pressure_hpa)
        self._seen.add("baro")

    def on_mag(self, mag_frd_gauss) -> None:
        self._mag = mag_frd_gauss
        self._seen.add("mag")

    # -- what changed ------------------------------------------------------------------------
    def take_resets(self) -> tuple[tuple[float, float, float], float] | None:
        """The position and yaw jumps of the resets since the last call ((dn, de, dd), dyaw), or None."""
        d, dyaw = self._reset_dpos, self._reset_dyaw
        if d == [0.0, 0.0, 0.0] and dyaw == 0.0:
            return None
        self._reset_dpos, self._reset_dyaw = [0.0, 0.0, 0.0], 0.0
        return (d[0], d[1], d[2]), dyaw

    def take_events(self) -> list[str]:
        ev, self.events = self.events, []
        return ev

    def _say(self, text: str) -> None:
        self.events.append(text)

    # -- update ------------------------------------------------------------------------------
    def _can_align(self) -> bool:
        """Aligning needs a magnetometer sample and a specific force that is gravity: within 20 %
        of g (the first samples of a plant settling on its legs can be near free fall, and a tilt
        taken from them is arbitrary)."""
        if self._mag is None or "imu" not in self._seen:
            return False
        f = self._last_accel
        return 0.8 * G_M_S2 <= math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2]) <= 1.2 * G_M_S2

    def _align_from_gravity_mag(self) -> None:
        """Tilt from the specific force, heading from the magnetometer (declination included)."""
        f = self._last_accel
        roll = math.atan2(-f[1], -f[2])
        pitch = math.atan2(f[0], math.sqrt(f[1] * f[1] + f[2] * f[2]))
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        m = self._mag
        mx = m[0] * cp + m[1] * sr * sp + m[2] * cr * sp
        my = m[1] * cr - m[2] * sr
        yaw = math.atan2(-my, mx) + math.atan2(MAG_NED_REF_GAUSS[1], MAG_NED_REF_GAUSS[0])
        self.att.q = quat_from_euler_zyx(yaw, pitch, roll)

    def _initialize(self) -> bool:
        """Initialise the position from its aid (and the attitude with it, if not aligned yet)."""
        t = self._time_us
        if self.aid == 0:
            if self._mocap is None:
                return False
            pos, q = self._mocap
            if self.att_initialized:  # aligned on gravity + mag: reset onto the mocap pose
                self.att.reset(tuple(q), self.r_mocap_att)
            else:
                self.att.q = tuple(q)
            for ax, p in zip(self.axes, pos):
                ax.reset(p)
            self.ctl["ev_pos"].start_active(t)
            self.ctl["ev_att"].start_active(t)
            return True
        if self._gps is None or self._baro_alt_m is None or not (self.att_initialized or self._can_align()):
            return False
        lat, lon, alt, vel = self._gps
        self._home = (lat, lon, alt)
        self._baro_offset_m = self._baro_alt_m
        if not self.att_initialized:
            self._align_from_gravity_mag()
        for ax, v in zip(self.axes, vel):
            ax.reset(0.0, v, var_p=1.0, var_v=0.1)
        self._gps = None
        for name in ("gnss_pos", "gnss_vel", "baro_hgt", "grav_mag"):
            self.ctl[name].start_active(t)
        return True

    def update(self, time_us: int, dt_s: float) -> VehicleState | None:
        self._time_us = time_us
        n = self._n
        if n:
            inv = 1.0 / n
            s, g = self._acc_sum, self._gyro_sum
            self._last_accel = (s[0] * inv, s[1] * inv, s[2] * inv)
            self._last_gyro = (g[0] * inv, g[1] * inv, g[2] * inv)
            s[0] = s[1] = s[2] = g[0] = g[1] = g[2] = 0.0
            self._n = 0
            if self._imu_us is None:
                self._seen.add("imu")
            self._imu_us = time_us
        ctl = self.ctl
        for c in ctl.values():
            was = c.active
            c.poll(time_us)
            if was and not c.active:
                self._say(f"{c.name} fusion stopped: {c.stop_reason}")
        if not self.in_air:
            ctl["ev_pos"].landed()
        if not self.initialized:
            self.initialized = self._initialize()
            if self.initialized:
                self.att_initialized = True
                self._aid_us = time_us  # the position was just set from its aid
            elif not self.att_initialized:
                if not self._can_align():
                    return None
                self._align_from_gravity_mag()
                self.att_initialized = True
                ctl["grav_mag"].start_active(time_us)
        att = self.att
        att.predict(self._last_gyro, dt_s)
        ev_att = ctl["ev_att"]
        if self.aid == 0 and self.initialized and self._mocap is not None:
            self._attitude_aid("ev_att", att.error_from_reference(self._mocap[1]), self.r_mocap_att,
                               lambda: att.reset(tuple(self._mocap[1]), self.r_mocap_att))
        if self.aid == 0 and self.initialized and ev_att.active and ctl["grav_mag"].active:
            ctl["grav_mag"].stop("motion capture is back")  # standby again, as GPS is
            self._say("grav_mag fusion stopped: motion capture is back")
        if not (self.aid == 0 and self.initialized and ev_att.active):
            # Gravity and the magnetometer hold the attitude whenever motion capture does not.
            err = att.error_from_gravity_mag(self._last_accel, self._mag, MAG_NED_REF_GAUSS)
            self._attitude_aid("grav_mag", err, self.r_grav, self._realign if self._mag is not None else None)
            self._mag = None
        q = att.q
        b = att.bias
        gy = self._last_gyro
        omega = (gy[0] - b[0], gy[1] - b[1], gy[2] - b[2])
        yaw, pitch, roll = quat_to_euler_zyx(q)
        self._attitude = (time_us, q, yaw, pitch, roll, omega)
        if not self.initialized:
            return None
        fa = self._last_accel
        a_w = rotate(q, fa)
        acc = (a_w[0], a_w[1], a_w[2] + G_M_S2)
        for ax, a in zip(self.axes, acc):
            ax.predict(a, dt_s)
        if self.aid == 0 and self._mocap is not None:
            self._position_aid("ev_pos", self._mocap[0], self.r_mocap, reset_allowed=True)
            if ctl["ev_pos"].active and (ctl["gnss_pos"].active or ctl["baro_hgt"].active):
                for name in ("gnss_pos", "gnss_vel", "baro_hgt"):
                    if ctl[name].active:
                        ctl[name].stop("motion capture is back")
                        self._say(f"{name} fusion stopped: motion capture is back")
        self._mocap = None
        if self._gps is not None:
            self._gps_aid()
            self._gps = None
        if self._baro_alt_m is not None:
            self._baro_aid()
            self._baro_alt_m = None
        if self.acc_lp_hz > 0.0:
            k = 1.0 - math.exp(-2.0 * math.pi * self.acc_lp_hz * dt_s)
            f = self._acc_f
            self._acc_f = (f[0] + k * (acc[0] - f[0]), f[1] + k * (acc[1] - f[1]), f[2] + k * (acc[2] - f[2]))
        else:
            self._acc_f = acc
        x, y, z = self.axes
        return VehicleState(time_us, (x.p, y.p, z.p), (x.v, y.v, z.v), self._acc_f, q, yaw, pitch, roll, omega)

    def _failover(self) -> bool:
        """Motion capture is the aid but is not being fused: GPS and the barometer take over."""
        return self.aid == 0 and not self.ctl["ev_pos"].active

    def _gps_aid(self) -> None:
        lat, lon, alt, vel = self._gps
        ctl = self.ctl
        if self._home is None:
            if self.aid != 0 or not ctl["ev_pos"].active:
                return
            # Motion capture aids: tie GPS to the local frame at the first fix, such that the fix maps
            # onto the current estimate (the origin the fallback to GPS will use).
            lat0, lon0 = lat, lon
            n, e, d = (ax.p for ax in self.axes)
            self._home = (lat0 - math.degrees(n / EARTH_RADIUS_M),
                          lon0 - math.degrees(e / (EARTH_RADIUS_M * math.cos(math.radians(lat0)))), alt + d)
            return
        lat0, lon0, alt0 = self._home
        z = (math.radians(lat - lat0) * EARTH_RADIUS_M,
             math.radians(lon - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0)), -(alt - alt0))
        if self.aid == 1 or self._failover():
            other = self.aid == 0 and ctl["ev_pos"].active
            self._position_aid("gnss_pos", z, self.r_gps, reset_allowed=not other)
            self._velocity_aid("gnss_vel", vel, self.r_gps_v, reset_allowed=not other)
        else:  # standby: the innovations are reported, nothing is fused
            self._report_position("gnss_pos", z, self.r_gps)

    def _baro_aid(self) -> None:
        ctl = self.ctl
        alt = self._baro_alt_m
        height_aided = self.aid == 0 and ctl["ev_pos"].active
        if height_aided or self._baro_offset_m is None:
            # Height comes from motion capture: keep the barometer's offset to it (a slow average, so the
            # fallback starts where the estimate is) and report its innovation.
            zz = self.axes[2]
            off = alt + zz.p
            self._baro_offset_m = off if self._baro_offset_m is None else self._baro_offset_m + 0.02 * (off - self._baro_offset_m)
            y, s = zz.position_innovation(-(alt - self._baro_offset_m), self.r_baro)
            self._sources["baro_hgt"] = (self._time_us, (y,), (s,), False)
            return
        z = -(alt - self._baro_offset_m)
        ax = self.axes[2]
        y, s = ax.position_innovation(z, self.r_baro)
        d = self._decide("baro_hgt", (y,), (s,), (self.r_baro,), True, self.in_air)
        self._sources["baro_hgt"] = (self._time_us, (y,), (s,), d != "reject")
        if d == "fuse":
            ax.apply_position(y, s)
        elif d == "reset":
            self._reset_axes((None, None, z), self.r_baro, "baro_hgt", ctl["baro_hgt"].reset_kind)

    # -- fusion: innovation first, then the gate decides (`aiding.SourceControl`) ------------------
    def _decide(self, name: str, innovation, innovation_var, obs_var, reset_allowed: bool, in_air: bool) -> str:
        c = self.ctl[name]
        was = c.active
        d = c.decide(self._time_us, innovation, innovation_var, obs_var, reset_allowed, in_air)
        if was and not c.active:
            self._say(f"{name} fusion stopped: {c.stop_reason}")
        elif not was and c.active and d == "fuse" and self.initialized:
            self._say(f"{name} fusion started")
        return d

    def _realign(self) -> None:
        self._align_from_gravity_mag()
        self.att.reset(self.att.q, self.r_grav)

    def _attitude_aid(self, name: str, err, var, reset) -> None:
        att = self.att
        S = att.innovation_variance(var)
        R = var if isinstance(var, tuple) else (var, var, var)
        d = self._decide(name, err, S, R, reset is not None, self.in_air)
        self._sources[name] = (self._time_us, err, S, d != "reject")
        if d == "fuse":
            att.correct(err, var)
        elif d == "reset":
            yaw0 = quat_to_euler_zyx(att.q)[0]
            reset()
            dyaw = math.remainder(quat_to_euler_zyx(att.q)[0] - yaw0, 2.0 * math.pi)
            kind = self.ctl[name].reset_kind
            if kind == "jump":
                self._reset_dyaw += dyaw
            self.quat_reset_counter += 1
            self._say(f"{name}: attitude reset onto a consistent new measurement ({kind}, yaw "
                      f"{math.degrees(dyaw):+.1f} deg)")

    def _position_aid(self, name: str, z, r_var: float, reset_allowed: bool) -> None:
        x, y, zz = self.axes
        (yx, sx), (yy, sy), (yz, sz) = (x.position_innovation(z[0], r_var), y.position_innovation(z[1], r_var),
                                        zz.position_innovation(z[2], r_var))
        innov, S = (yx, yy, yz), (sx, sy, sz)
        d = self._decide(name, innov, S, (r_var,) * 3, reset_allowed, self.in_air)
        self._sources[name] = (self._time_us, innov, S, d != "reject")
        if d == "fuse":
            x.apply_position(yx, sx)
            y.apply_position(yy, sy)
            zz.apply_position(yz, sz)
            self._aid_us = self._time_us
        elif d == "reset":
            self._reset_axes(z, r_var, name, self.ctl[name].reset_kind)
            self._aid_us = self._time_us

    def _report_position(self, name: str, z, r_var: float) -> None:
        x, y, zz = self.axes
        (yx, sx), (yy, sy), (yz, sz) = (x.position_innovation(z[0], r_var), y.position_innovation(z[1], r_var),
                                        zz.position_innovation(z[2], r_var))
        self._sources[name] = (self._time_us, (yx, yy, yz), (sx, sy, sz), False)

    def _velocity_aid(self, name: str, z, r_var: float, reset_allowed: bool) -> None:
        x, y, zz = self.axes
        (yx, sx), (yy, sy), (yz, sz) = (x.velocity_innovation(z[0], r_var), y.velocity_innovation(z[1], r_var),
                                        zz.velocity_innovation(z[2], r_var))
        innov, S = (yx, yy, yz), (sx, sy, sz)
        d = self._decide(name, innov, S, (r_var,) * 3, reset_allowed, self.in_air)
        self._sources[name] = (self._time_us, innov, S, d != "reject")
        if d == "fuse":
            x.apply_velocity(yx, sx)
            y.apply_velocity(yy, sy)
            zz.apply_velocity(yz, sz)
        elif d == "reset":
            for ax, v in zip(self.axes, z):
                ax.reset_velocity(v, r_var)
            self._say(f"{name}: velocity reset onto a consistent new measurement")

    def _reset_axes(self, z, r_var: float, name: str, kind: str) -> None:
        """Reset the position (the axes given; None keeps one) onto a measurement. A "jump" (the
        source moved) is noted for the setpoints to follow; after a "drift" (the prediction ran
        away) the measurement is where the vehicle really is, and the setpoints stay; the velocity
        is corrected by the innovation's growth rate (EKF2 resets velocity with position when it
        starts again on a source after dead reckoning)."""
        jump2 = 0.0
        rate = iter(self.ctl[name].reset_rate)  # one per measured axis, in order
        for i, (ax, p) in enumerate(zip(self.axes, z)):
            if p is None:
                continue
            d = p - ax.p
            jump2 += d * d
            if kind == "jump":
                self._reset_dpos[i] += d
            ax.reset_position(p, r_var)
            r = next(rate, 0.0)
            if kind == "drift":
                # The prediction ran away from a source that agrees with itself: its velocity is wrong
                # by how fast the innovation grew. Take that out and leave the velocity uncertain, so
                # the next samples (now inside the gate) finish the job.
                ax.reset_velocity(ax.v + r, max(ax.P11, DRIFT_RESET_VEL_VAR))
        self.pos_reset_counter += 1
        self._say(f"{name}: position reset onto a consistent new measurement ({kind}, {math.sqrt(jump2):.2f} m)")

    # -- what the estimator knows ------------------------------------------------------------
    def attitude(self) -> AttitudeEstimate | None:
        """The latest attitude, once aligned (also while there is no position estimate)."""
        a = self._attitude
        return AttitudeEstimate(*a) if a is not None else None

    def health(self, now_us: int) -> EstimatorHealth:
        key = (now_us, self._time_us)
        if self._health is not None and self._health[0] == key:  # several readers in one poll
            return self._health[1]
        h = self._compute_health(now_us)
        self._health = (key, h)
        return h

    def _compute_health(self, now_us: int) -> EstimatorHealth:
        ctl = self.ctl
        aided = self._aid_us is not None and now_us - self._aid_us <= self.noaid_us
        imu_fresh = self._imu_us is not None and now_us - self._imu_us <= 100_000
        pos_valid = self.initialized and aided
        x, y, z = self.axes
        if self.initialized:
            eph = math.sqrt(x.P00 + y.P00)
            epv = math.sqrt(z.P00)
            evh = math.sqrt(x.P11 + y.P11)
            pvar, vvar = (x.P00, y.P00, z.P00), (x.P11, y.P11, z.P11)
        else:
            eph = epv = evh = math.nan
            pvar = vvar = (math.nan,) * 3
        avar = self.att.angle_variance if self.att_initialized else (math.nan,) * 3
        sources = tuple(AidSource(name, t, innov, var, self.gates[name], innovation_test_ratio(innov, var, self.gates[name]),
                                  fused) for name, (t, innov, var, fused) in self._sources.items())
        horizontal = [n for n in ("ev_pos", "gnss_pos") if ctl[n].active]
        failing = tuple(f"{c.name}: {c.problem}" for c in ctl.values()
                        if c.problem is not None and (c.active or c.rejected or c.stop_reason))
        if pos_valid:
            problem = None
        elif "imu" not in self._seen:
            problem = MISSING_IMU
        elif not self.initialized:
            if self.aid == 0 or "gps" not in self._seen:
                problem = MISSING_AID[self.aid]
            elif "baro" not in self._seen:
                problem = MISSING_BARO
            else:
                problem = MISSING_MAG
        else:
            what = "motion capture (ODOMETRY)" if self.aid == 0 else "GPS (HIL_GPS)"
            why = "; ".join(f"{c.name}: {c.stop_reason or 'innovation rejected'}"
                            for c in (ctl["ev_pos"], ctl["gnss_pos"]) if not c.active and (c.stop_reason or c.rejected))
            problem = f"position aid lost: no {what} fused for more than {self.noaid_us * 1e-6:g} s" + \
                (f" ({why})" if why else "")
        height = self.initialized and any(ctl[n].active for n in ("ev_pos", "gnss_pos", "baro_hgt")) and (
            self._aid_us is not None or ctl["baro_hgt"].active)
        return EstimatorHealth(
            time_us=now_us, aid="mocap" if self.aid == 0 else "gps", tilt_aligned=self.att_initialized,
            yaw_aligned=self.att_initialized, attitude_valid=self.att_initialized and imu_fresh,
            velocity_valid=pos_valid, position_valid=pos_valid, height_valid=pos_valid or height,
            dead_reckoning=self.initialized and not horizontal, pos_horiz_accuracy_m=eph, pos_vert_accuracy_m=epv,
            vel_accuracy_m_s=evh, pos_var_ned_m2=pvar, vel_var_ned_m2_s2=vvar, att_var_rad2=avar, sources=sources,
            problem=problem, aiding=tuple(c.name for c in ctl.values() if c.active), failing=failing,
            rejected=tuple(c.name for c in ctl.values() if c.rejected),
            resets=tuple((c.name, c.reset_us) for c in ctl.values() if c.reset_us is not None),
            pos_reset_counter=self.pos_reset_counter, quat_reset_counter=self.quat_reset_counter)


def baro_altitude_m(pressure_hpa: float) -> float:
    """Pressure altitude of the ISA troposphere (the formula PX4's barometer drivers use)."""
    return 44330.0 * (1.0 - (pressure_hpa / 1013.25) ** 0.190284)


class TruthSource:
    """Ground truth as the state estimate (simulation only): nothing to gate, never a reset."""

    def __init__(self) -> None:
        self._truth = None
        self._time_us = 0
        self.in_air = False

    def take_resets(self) -> None:
        return None

    def take_events(self) -> list[str]:
        return []

    def on_truth(self, pos_ned_m, vel_ned_m_s, acc_ned_m_s2, q_wxyz, omega_frd_rad_s) -> None:
        self._truth = (pos_ned_m, vel_ned_m_s, acc_ned_m_s2, q_wxyz, omega_frd_rad_s)

    def update(self, time_us: int, dt_s: float) -> VehicleState | None:
        t = self._truth
        if t is None:
            return None
        self._time_us = time_us
        yaw, pitch, roll = quat_to_euler_zyx(t[3])
        return VehicleState(time_us, tuple(t[0]), tuple(t[1]), tuple(t[2]), tuple(t[3]), yaw, pitch, roll, tuple(t[4]))

    def attitude(self) -> AttitudeEstimate | None:
        t = self._truth
        if t is None:
            return None
        yaw, pitch, roll = quat_to_euler_zyx(t[3])
        return AttitudeEstimate(self._time_us, tuple(t[3]), yaw, pitch, roll, tuple(t[4]))

    def health(self, now_us: int) -> EstimatorHealth:
        """Ground truth is exact: valid as soon as it arrives, zero uncertainty, nothing fused."""
        ok = self._truth is not None
        zero = 0.0 if ok else math.nan
        return EstimatorHealth(now_us, "truth", ok, ok, ok, ok, ok, ok, False, zero, zero, zero, (zero,) * 3,
                               (zero,) * 3, (zero,) * 3, (),
                               None if ok else "no ground truth (SIM_GROUND_TRUTH or HIL_STATE_QUATERNION) received")
