"""What the ground station knows about one vehicle, from its telemetry (sans-IO), and PX4 mode names.

    st = VehicleState(sysid)
    st.update(msg, now)          # every message from the vehicle's system
    st.summary(now)              # rows (section, field, text) for `amv-gcs status`
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from mavlink_dialect import mavlink
from mavlink_dialect.statustext import StatustextJoiner, text_field


M = mavlink

# PX4 custom_mode = main << 16 | sub << 24 (px4_custom_mode.h): (main, sub) -> (PX4 name, QGC name)
PX4_MODES: dict[tuple[int, int], tuple[str, str]] = {
    (1, 0): ("MANUAL", "Manual"), (2, 0): ("ALTCTL", "Altitude"), (3, 0): ("POSCTL", "Position"),
    (3, 1): ("POSCTL.ORBIT", "Orbit"), (3, 2): ("POSCTL.SLOW", "Position Slow"),
    (4, 0): ("AUTO", "Mission"), (4, 1): ("AUTO.READY", "Ready"), (4, 2): ("AUTO.TAKEOFF", "Takeoff"),
    (4, 3): ("AUTO.LOITER", "Hold"), (4, 4): ("AUTO.MISSION", "Mission"), (4, 5): ("AUTO.RTL", "Return"),
    (4, 6): ("AUTO.LAND", "Land"), (4, 8): ("AUTO.FOLLOW_TARGET", "Follow Me"),
    (4, 9): ("AUTO.PRECLAND", "Precision Land"), (4, 10): ("AUTO.VTOL_TAKEOFF", "VTOL Takeoff"),
    **{(4, 10 + k): (f"AUTO.EXTERNAL{k}", f"External {k}") for k in range(1, 9)},
    (5, 0): ("ACRO", "Acro"), (6, 0): ("OFFBOARD", "Offboard"), (7, 0): ("STABILIZED", "Stabilized"),
    (8, 0): ("RATTITUDE", "Rattitude"), (9, 0): ("SIMPLE", "Simple"), (10, 0): ("TERMINATION", "Termination"),
    (11, 0): ("ALTITUDE_CRUISE", "Altitude Cruise"),
}
LANDED_STATES = {0: "undefined", 1: "on ground", 2: "in air", 3: "taking off", 4: "landing"}
EE_STATUS = {0: "idle", 1: "moving", 2: "reached", 3: "unreachable"}
MISSION_STATES = {0: "unknown", 1: "no mission", 2: "not started", 3: "active", 4: "paused", 5: "complete"}
# "The final end-effector error" of a task: the mean of the reported position_error over its last 5 s
# (one sample is noise-dominated: about +-1 mm on this vehicle), for `ee goto --wait` and `log plot`.
FINAL_WINDOW_S = 5.0
LINK_TIMEOUT_S = 3.0  # MAVSDK: a vehicle without a HEARTBEAT for 3 s is disconnected
SIGN_REJ = "SIGN_REJ"  # the vehicle's NAMED_VALUE_INT: frames its signing check refused


def signing_text(st: "VehicleState", have_key: bool) -> str:
    """What the frames seen so far say about the vehicle's signing, for the status views."""
    if st.signed_frames == 0:
        return "off (its messages are unsigned)" if st.unsigned_frames else "unknown (nothing heard)"
    if not have_key:
        return "on (its messages are signed; no --key-file to check them)"
    if st.verified_frames:
        return "on, with this key"
    return "on, with ANOTHER key (its signatures fail with this one)"


def px4_mode(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def mode_name(base_mode: int, custom_mode: int, autopilot: int = M.MAV_AUTOPILOT_PX4) -> str:
    """'Hold (AUTO.LOITER)' for PX4's custom_mode 0x03040000; the raw number for others."""
    if not base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return f"base mode {base_mode}"
    if autopilot != M.MAV_AUTOPILOT_PX4:
        return f"custom mode {custom_mode}"
    main, sub = px4_mode(custom_mode)
    names = PX4_MODES.get((main, sub))
    if names is None:
        return f"PX4 mode {main}/{sub}"
    return f"{names[1]} ({names[0]})"


def quat_to_euler(q) -> tuple[float, float, float]:
    """(roll, pitch, yaw) rad, ZYX, of a quaternion (w, x, y, z)."""
    w, x, y, z = (float(v) for v in q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


@dataclass
class VehicleState:
    sysid: int
    heartbeat: object = None
    last_heartbeat: float | None = None  # caller's clock
    first_seen: float | None = None
    messages: int = 0
    latest: dict = field(default_factory=dict)  # message type -> last message
    statustexts: list = field(default_factory=list)  # (now, severity, text), last 20
    reached: list = field(default_factory=list)  # MISSION_ITEM_REACHED seqs, in order
    signed_frames: int = 0  # frames with a MAVLink 2 signature ...
    verified_frames: int = 0  # ... of which verified with our key
    unsigned_frames: int = 0
    sign_rejected: int | None = None  # the vehicle's count of frames it refused (NAMED_VALUE_INT SIGN_REJ)
    _texts: StatustextJoiner = field(default_factory=StatustextJoiner, repr=False)

    def update(self, msg, now: float) -> None:
        if msg.get_srcSystem() != self.sysid:
            return
        self.messages += 1
        if self.first_seen is None:
            self.first_seen = now
        header = getattr(msg, "_header", None)
        if header is not None and header.incompat_flags & 0x01:
            self.signed_frames += 1
            self.verified_frames += bool(getattr(msg, "_signed", False))
        else:
            self.unsigned_frames += 1
        t = msg.get_type()
        if t == "NAMED_VALUE_INT" and text_field(msg.name) == SIGN_REJ:
            self.sign_rejected = msg.value
        if t == "HEARTBEAT":
            if msg.get_srcComponent() != M.MAV_COMP_ID_AUTOPILOT1:
                return  # a camera's or companion's heartbeat is not the vehicle's
            self.heartbeat = msg
            self.last_heartbeat = now
        elif t == "STATUSTEXT":
            text = self._texts.feed(msg)
            if text is None:
                return  # a chunk of a longer text: the rest is still to come
            self.statustexts.append((now, msg.severity, text.strip()))
            del self.statustexts[:-20]
        elif t == "MISSION_ITEM_REACHED":
            self.reached.append(msg.seq)
        self.latest[t] = msg

    # -- derived -------------------------------------------------------------------------------
    @property
    def armed(self) -> bool | None:
        hb = self.heartbeat
        return None if hb is None else bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode(self) -> str:
        hb = self.heartbeat
        return "unknown" if hb is None else mode_name(hb.base_mode, hb.custom_mode, hb.autopilot)

    @property
    def px4_mode(self) -> tuple[int, int] | None:
        hb = self.heartbeat
        return None if hb is None else px4_mode(hb.custom_mode)

    @property
    def landed_state(self) -> int | None:
        m = self.latest.get("EXTENDED_SYS_STATE")
        return None if m is None else m.landed_state

    def connected(self, now: float) -> bool:
        return self.last_heartbeat is not None and now - self.last_heartbeat <= LINK_TIMEOUT_S

    def home_amsl_m(self) -> float | None:
        h = self.latest.get("HOME_POSITION")
        return None if h is None else h.altitude / 1000.0

    # -- the status view ---------------------------------------------------------------------------
    def summary(self, now: float) -> list[tuple[str, str, str]]:
        rows: list[tuple[str, str, str]] = []
        add = rows.append
        hb = self.heartbeat
        L = self.latest
        if hb is None:
            add(("vehicle", "sysid", f"{self.sysid} (no HEARTBEAT yet)"))
        else:
            ap = M.enums["MAV_AUTOPILOT"].get(hb.autopilot)
            vt = M.enums["MAV_TYPE"].get(hb.type)
            add(("vehicle", "sysid", f"{self.sysid}  {vt.name.removeprefix('MAV_TYPE_') if vt else hb.type}  "
                 f"{ap.name.removeprefix('MAV_AUTOPILOT_') if ap else hb.autopilot}"))
            add(("vehicle", "mode", self.mode))
            add(("vehicle", "armed", "ARMED" if self.armed else "disarmed"))
            st = M.enums["MAV_STATE"].get(hb.system_status)
            add(("vehicle", "system status", st.name.removeprefix("MAV_STATE_") if st else str(hb.system_status)))
        if self.landed_state is not None:
            add(("vehicle", "landed", LANDED_STATES.get(self.landed_state, str(self.landed_state))))
        ss = L.get("SYS_STATUS")
        if ss is not None and ss.onboard_control_sensors_present & M.MAV_SYS_STATUS_PREARM_CHECK:
            ok = ss.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
            add(("vehicle", "pre-arm checks", "passing" if ok else "FAILING"))
        age = None if self.last_heartbeat is None else now - self.last_heartbeat
        link = "no heartbeat" if age is None else ("OK" if age <= LINK_TIMEOUT_S else "LOST")
        add(("link", "heartbeat", link + ("" if age is None else f", {age:.1f} s ago")))
        add(("link", "messages", str(self.messages)))
        if self.signed_frames:
            add(("link", "signing", "signed" + (f", {self.verified_frames} verified" if self.verified_frames else "")))
        if self.sign_rejected is not None:
            add(("link", "rejected by vehicle", f"{self.sign_rejected} frames (failed its signing check)"))
        s = L.get("SYS_STATUS")
        b = L.get("BATTERY_STATUS")
        if s is not None or b is not None:
            volt = s.voltage_battery / 1000.0 if s is not None and s.voltage_battery != 65535 else math.nan
            rem = s.battery_remaining if s is not None else b.battery_remaining
            cur = s.current_battery / 100.0 if s is not None and s.current_battery >= 0 else math.nan
            add(("battery", "battery", f"{volt:.2f} V  {cur:.1f} A  {rem if rem >= 0 else '?'} %"))
        p = L.get("LOCAL_POSITION_NED")
        if p is not None:
            add(("position", "local NED", f"{p.x:+.3f} {p.y:+.3f} {p.z:+.3f} m"))
            add(("position", "velocity NED", f"{p.vx:+.2f} {p.vy:+.2f} {p.vz:+.2f} m/s"))
        g = L.get("GLOBAL_POSITION_INT")
        if g is not None:
            add(("position", "global", f"{g.lat * 1e-7:.7f} {g.lon * 1e-7:.7f}  {g.alt / 1000:.2f} m AMSL  "
                 f"{g.relative_alt / 1000:.2f} m above home"))
        a = L.get("ATTITUDE")
        if a is not None:
            add(("position", "attitude", f"roll {math.degrees(a.roll):+.1f}  pitch {math.degrees(a.pitch):+.1f}  "
                 f"yaw {math.degrees(a.yaw):+.1f} deg"))
        e = L.get("END_EFFECTOR_STATE")
        if e is not None:
            r, pt, y = quat_to_euler(e.q)
            add(("end effector", "position NED", "{:+.4f} {:+.4f} {:+.4f} m".format(*e.position)))
            add(("end effector", "attitude", f"roll {math.degrees(r):+.1f}  pitch {math.degrees(pt):+.1f}  "
                 f"yaw {math.degrees(y):+.1f} deg"))
            if all(math.isfinite(v) for v in e.target):
                add(("end effector", "target NED", "{:+.4f} {:+.4f} {:+.4f} m".format(*e.target)
                     + f"  pitch {math.degrees(e.target_pitch):+.1f}  yaw {math.degrees(e.target_yaw):+.1f} deg"))
                add(("end effector", "error", f"{e.position_error * 1000:.2f} mm  "
                     f"{math.degrees(e.attitude_error):.2f} deg"))
            else:
                add(("end effector", "target", "none"))
            add(("end effector", "status", EE_STATUS.get(e.status, str(e.status))))
        j = L.get("ARM_JOINT_STATE")
        if j is not None:
            n = max(0, min(j.joint_count, 4))
            add(("arm", "joints", "  ".join(f"q{i + 1} {math.degrees(j.position[i]):+.2f} deg" for i in range(n))))
            if any(math.isfinite(j.effort[i]) for i in range(n)):
                add(("arm", "torques", "  ".join(f"tau{i + 1} {j.effort[i]:+.3f} N m" for i in range(n))))
        mc = L.get("MISSION_CURRENT")
        if mc is not None:
            total = "none" if mc.total in (0, 65535) else str(mc.total)
            add(("mission", "mission", f"item {mc.seq} of {total}, "
                 f"{MISSION_STATES.get(getattr(mc, 'mission_state', 0), '?')}"))
        if self.statustexts:
            _, sev, text = self.statustexts[-1]
            name = M.enums["MAV_SEVERITY"].get(sev)
            add(("messages", "last", f"[{name.name.removeprefix('MAV_SEVERITY_') if name else sev}] {text}"))
        return rows
