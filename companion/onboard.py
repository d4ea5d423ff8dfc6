"""The companion computer's stack: routing, component 191's services, CLIK, the joint loop. Sans-IO.

    c = Companion(params, system_id)
    c.receive("fc" | "api" | "gcs", datagram, now_us)     bytes from a link
    tau = c.servo_cycle(now_us, q_rad, qdot_rad_s)        one joint-loop cycle on fresh servo readings
    out = c.poll(now_us)                                  {link: bytes} to send

`now_us` is the companion's clock (monotonic time on hardware; the servo bus's tick in lockstep
SITL). Everything the flight controller reports is converted into it (`companion.fc_client`).

Routing (`companion.router`) connects the flight-controller link and the ground links as
mavlink-router does; only common.xml messages are let out to the flight controller. The mission
protocol between them goes through `companion.mission_proxy`. The companion itself is component
191 (MAV_COMP_ID_ONBOARD_COMPUTER) of the vehicle's system and serves:

- HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID) at 1 Hz, END_EFFECTOR_STATE and
  ARM_JOINT_STATE (the dialect) at 10 Hz to the ground links, STATUSTEXT for its events;
- COMMAND_LONG / COMMAND_INT MAV_CMD_NAV_END_EFFECTOR_WAYPOINT: fly the end-effector there and
  hold it (the companion switches the flight controller to OFFBOARD; the ground ends it with any
  mode change); SET_END_EFFECTOR_POSITION_TARGET: an offboard end-effector stream, forwarded as
  position setpoints while it is fresh (the ground switches to OFFBOARD itself, as with PX4's
  own offboard; when the stream stops, so do the setpoints, and PX4's offboard-loss failsafe acts);
- the parameter protocol for its own parameters (the arm, CLIK, joint-loop ones: the autopilot's
  declarations, `COMPANION_GROUPS`);
- the end-effector waypoints of the vehicle's mission (`mission_proxy`).

Control: the autopilot's own module shells, unchanged: `ReferenceShell` (the target, the
minimum-jerk path and CLIK eq. 14) at SCH_CLIK_HZ on the flight controller's state, and
`JointShell` (eq. 19 with gravity feed-forward) on every servo cycle. CLIK's body references go to
PX4 as offboard setpoints: position, velocity feed-forward, yaw and yaw rate, no acceleration;
the joint references stay here. The velocity is CLIK_VEL_FF times CLIK's rate, the feed-forward
the flight controller's own end-effector mode gives its position loop: PX4 applies a setpoint's
velocity at gain 1, and CLIK's rate is no trajectory's velocity (eq. 14 compensates the measured
roll and pitch rates in it), so at gain 1 it closes a fast loop through the attitude that the
onboard mode does not have. For the same reason no acceleration is sent: the difference of that
rate jumps by metres per second squared from one 20 ms sample to the next (it was sent before,
and PX4 would have applied it as the tilt feed-forward). The servos hold the stowed arm while the flight
controller is armed and get no torque while it is disarmed (as the onboard joint loop).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

from mavlink_dialect import Codec, mavlink
from pymavlink.dialects.v20 import common as _common

from autopilot.commander import Commander
from autopilot.core import JointShell, ReferenceShell
from autopilot.geofence import Geofence
from autopilot.kinematics import ArmGeometry
from autopilot.mavlink.param_service import ParamService
from autopilot.mavlink.telemetry import Telemetry
from autopilot.params import ParamStore
from autopilot.topics import Bus, EeTarget, JointState, TrajectorySetpoint
from companion.fc_client import PX4_AUTO_MISSION, PX4_MAIN_AUTO, FlightController
from companion.mission_proxy import MissionProxy
from companion.mocap import MocapForwarder
from companion.offboard import NO_ACC, Offboard, Setpoint
from companion.router import LOCAL, Router

M = mavlink
COMPANION_COMPID = M.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
COMMON_IDS = frozenset(_common.mavlink_map)
COMPANION_GROUPS = ("arm", "joint", "clik")
COMPANION_PARAMS_EXTRA = ("SCH_JNT_HZ", "SCH_CLIK_HZ", "EE_ACC_RAD", "EE_MIN_ALT", "GF_MAX_HOR_DIST", "GF_MAX_VER_DIST",
                          "MAV_SYS_ID")
HEARTBEAT_US = 1_000_000
EE_STATE_US = 100_000
EE_STREAM_TIMEOUT_US = 500_000
WITHIN_US = 500_000  # an EE waypoint is reached after this long within its radius (the navigator's rule)
_MISSION_IDS = frozenset((M.MAVLINK_MSG_ID_MISSION_COUNT, M.MAVLINK_MSG_ID_MISSION_ITEM_INT, M.MAVLINK_MSG_ID_MISSION_ITEM,
                          M.MAVLINK_MSG_ID_MISSION_ACK, M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL))


class ParamView:
    """The companion's parameters: a subset of the autopilot's declarations, in one ParamStore."""

    def __init__(self, store: ParamStore):
        from autopilot.params import PARAM_DEFS

        self.store = store
        self.names = [d.name for d in PARAM_DEFS if d.group in COMPANION_GROUPS or d.name in COMPANION_PARAMS_EXTRA]

    def __getitem__(self, name: str) -> float:
        return self.store[name]

    def get(self, name: str) -> float:
        if name not in self.names:
            from autopilot.params import ParamError

            raise ParamError(f"unknown parameter {name!r}")
        return self.store.get(name)

    def set(self, name: str, value: float) -> float:
        if name not in self.names:
            from autopilot.params import ParamError

            raise ParamError(f"unknown parameter {name!r}")
        return self.store.set(name, value)

    def items(self):
        return iter([(n, self.store[n]) for n in self.names])

    def __len__(self) -> int:
        return len(self.names)


class TargetRules:
    """The autopilot commander's end-effector target checks (one definition), with the companion's
    home (the flight controller's HOME_POSITION) and limits."""

    ee_target_problem = Commander.ee_target_problem
    geofence_violation = Commander.geofence_violation

    def __init__(self, params):
        self.params = params
        self.home: tuple[float, float, float] | None = None
        self.origin = None  # GF_MAX_HOR_DIST / GF_MAX_VER_DIST here; the fence mission is the FC's
        self.geofence = Geofence(params)


class Companion:
    def __init__(self, params: ParamStore, system_id: int, ground: tuple[str, ...] = ("api", "gcs"),
                 params_file=None, setpoint_hz: float = 50.0):
        self.params = params
        self.view = ParamView(params)
        self.system_id = system_id
        self.own = (system_id, COMPANION_COMPID)
        self.ground_names = ground
        self.links = ("fc", *ground)
        fc_only = {"fc": lambda mid: mid in COMMON_IDS}
        self.router = Router(list(self.links), self.own, allow_out=fc_only)
        self.codecs = {name: Codec(system_id, COMPANION_COMPID) for name in self.links}
        self.local = Codec(system_id, COMPANION_COMPID)
        self._relay = Codec(system_id, COMPANION_COMPID).mav  # re-framing proxied messages
        self.fc = FlightController(self.own, system_id)
        self.offboard = Offboard(self.fc, setpoint_hz)
        self.rules = TargetRules(params)
        self.proxy = MissionProxy(validate=self._validate_item)
        self.param_service = ParamService(self.view, params_file, on_change=self._param_changed,
                                          system_id=system_id, component_id=COMPANION_COMPID)
        self.load_warnings = self.param_service.load() if params_file is not None else []
        self.geom = ArmGeometry.from_params(params)
        self.bus = Bus()
        self.reference = ReferenceShell(self.bus, params, self.geom)
        self.joint = JointShell(self.bus, params, self.geom)
        self._telemetry = Telemetry(SimpleNamespace(core=SimpleNamespace(bus=self.bus, geom=self.geom), params=params))
        self.clik_period_us = int(round(1e6 / params["SCH_CLIK_HZ"]))
        self._next_clik_us = 0
        self._last_clik_us: int | None = None
        self._prev_ref = None
        self._out: dict[str, list[bytes]] = {n: [] for n in self.links}
        self._next_hb_us = 0
        self._next_ee_us = 0
        self._armed = False
        self.task: str | None = None  # None, "goto", "stream", "mission"
        self._task_target: EeTarget | None = None
        self._stream_us = 0
        self._mission_seq: int | None = None
        self._mission_done_seq: int | None = None
        self._mission_phase = ""
        self._within_since: int | None = None
        self._hold_until: int | None = None
        self._finish_cmds: list = []
        self.joint_cycles = 0
        self.now_us = 0
        self.mocap = MocapForwarder()
        self.timeline: list = []  # scenario targets (time_s, EeTarget), flown from the first flying state
        self._timeline_t0: int | None = None

    def on_mocap(self, time_us: int, pos_ned_m, q_wxyz) -> None:
        """A motion-capture pose on the companion (its clock): to EKF2 as external vision."""
        m = self.mocap.on_pose(time_us, pos_ned_m, q_wxyz)
        if m is not None:
            self._out["fc"].append(self.local.pack(m))

    # -- parameters ---------------------------------------------------------------------------
    def _param_changed(self, name: str, value: float) -> None:
        self.reference.configure(self.params)
        self.joint.configure(self.params)

    # -- links --------------------------------------------------------------------------------
    def receive(self, link: str, data: bytes, now_us: int) -> None:
        self.now_us = max(self.now_us, now_us)
        for msg in self.codecs[link].parse(data, final=True):
            self._route(link, msg, now_us)

    def _route(self, src: str, msg, now_us: int) -> None:
        if msg.get_msgId() in _MISSION_IDS:
            if src != "fc":
                fwd, replies = self.proxy.from_ground(msg)
                for r in replies:
                    self._send_local(r)
                if fwd is None:
                    return
                msg = self._reframe(fwd, msg)
            else:
                msg = self._reframe(self.proxy.from_fc(msg), msg)
        for dst in self.router.route(src, msg):
            if dst == LOCAL:
                self._handle(src, msg, now_us)
            else:
                self._out[dst].append(bytes(msg.get_msgbuf()))

    def _reframe(self, new, old):
        """`new` framed as `old` was (same source and sequence) if it is a different message."""
        if new is old:
            return old
        mav = self._relay
        mav.srcSystem, mav.srcComponent, mav.seq = old.get_srcSystem(), old.get_srcComponent(), old.get_seq()
        new.pack(mav)  # sets the frame (_msgbuf) and header from mav's ids and sequence
        return new

    def _send_local(self, msg) -> None:
        """A message from component 191, through the router (to the ground links and, if common, the FC)."""
        data = self.local.pack(msg)
        parsed = self.local.parse(data, final=True)[0]
        for dst in self.router.route(LOCAL, parsed):
            self._out[dst].append(data)

    def say(self, severity: int, text: str) -> None:
        self._send_local(M.MAVLink_statustext_message(severity=severity, text=text[:50].encode()))

    # -- component 191 ------------------------------------------------------------------------
    def _for_us(self, msg) -> bool:
        return getattr(msg, "target_system", 0) in (0, self.system_id) and \
            getattr(msg, "target_component", 0) in (0, COMPANION_COMPID)

    def _handle(self, src: str, msg, now_us: int) -> None:
        mid = msg.get_msgId()
        if src == "fc":
            for r in self.fc.handle(msg, now_us):
                data = self.local.pack(r)
                self._out["fc"].append(data)
            return
        if not self._for_us(msg):
            return
        if mid in (M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT):
            if getattr(msg, "target_component", 0) != COMPANION_COMPID:
                return  # broadcast commands are the flight controller's business
            self._command(msg, now_us)
        elif mid == M.MAVLINK_MSG_ID_SET_END_EFFECTOR_POSITION_TARGET:
            self._ee_stream(msg, now_us)
        else:
            for r in self.param_service.handle(msg, now_us):
                self._send_local(r)

    def _ack(self, msg, result: int, reason: str = "") -> None:
        self._send_local(M.MAVLink_command_ack_message(command=msg.command, result=result, progress=0, result_param2=0,
                                                       target_system=msg.get_srcSystem(),
                                                       target_component=msg.get_srcComponent()))
        if reason:
            self.say(M.MAV_SEVERITY_WARNING if result != M.MAV_RESULT_UNSUPPORTED else M.MAV_SEVERITY_INFO, reason)

    def _flying(self) -> str | None:
        hb = self.fc.heartbeat
        if not self.fc.alive or hb is None:
            return "no flight controller"
        if not hb.armed:
            return "not armed"
        if self.fc.landed_state not in (M.MAV_LANDED_STATE_IN_AIR, M.MAV_LANDED_STATE_UNDEFINED):
            return "not flying"
        if self.fc.state is None or self.bus.joints is None:
            return "no vehicle or arm state"
        return None

    def _command(self, msg, now_us: int) -> None:
        if msg.command != M.MAV_CMD_NAV_END_EFFECTOR_WAYPOINT:
            self._ack(msg, M.MAV_RESULT_UNSUPPORTED, f"command {msg.command} not supported by the companion")
            return
        is_int = msg.get_msgId() == M.MAVLINK_MSG_ID_COMMAND_INT
        frame = getattr(msg, "frame", M.MAV_FRAME_LOCAL_NED)
        if frame != M.MAV_FRAME_LOCAL_NED:
            self._ack(msg, M.MAV_RESULT_DENIED, "End-effector target: only MAV_FRAME_LOCAL_NED")
            return
        pos = (msg.x * 1e-4, msg.y * 1e-4, msg.z) if is_int else (msg.param5, msg.param6, msg.param7)
        target = self._target(pos, msg.param3, msg.param4)
        problem = self._flying() or self._problem(target)
        if problem:
            result = M.MAV_RESULT_TEMPORARILY_REJECTED if problem == self._flying() else M.MAV_RESULT_DENIED
            self._ack(msg, result, f"End-effector target denied: {problem}")
            return
        self._start_task("goto", target, now_us)
        self._ack(msg, M.MAV_RESULT_ACCEPTED)

    def _target(self, pos, pitch_deg: float, yaw_deg: float) -> EeTarget:
        cur = self.bus.ee_target
        st = self.fc.state
        pitch = math.radians(pitch_deg) if math.isfinite(pitch_deg) else (cur.pitch_rad if cur else 0.0)
        yaw = math.radians(yaw_deg) if math.isfinite(yaw_deg) else (cur.yaw_rad if cur else (st.yaw_rad if st else 0.0))
        return EeTarget(tuple(float(v) for v in pos), yaw, pitch)

    def _problem(self, target: EeTarget) -> str | None:
        self.rules.home = self.fc.home_ned_m
        return self.rules.ee_target_problem(target)

    def _validate_item(self, it):
        target = self._target(it.pos_ned_m, it.pitch_deg, it.yaw_deg)
        problem = self._problem(target)
        if problem is None:
            return None
        code = M.MAV_MISSION_INVALID_PARAM3 if "pitch" in problem else (
            M.MAV_MISSION_INVALID_PARAM7 if "altitude" in problem or "higher" in problem else M.MAV_MISSION_INVALID_PARAM5_X)
        return code, f"end-effector target {problem}"

    def _ee_stream(self, msg, now_us: int) -> None:
        if msg.coordinate_frame != M.MAV_FRAME_LOCAL_NED:
            self.say(M.MAV_SEVERITY_WARNING, f"Offboard EE target: frame {msg.coordinate_frame} unsupported")
            return
        cur = self.bus.ee_target
        yaw = (cur.yaw_rad if cur else (self.fc.state.yaw_rad if self.fc.state else 0.0)) if msg.type_mask & 1 else msg.yaw
        pitch = (cur.pitch_rad if cur else 0.0) if msg.type_mask & 2 else msg.pitch
        target = EeTarget((msg.x, msg.y, msg.z), yaw, pitch)
        problem = self._flying() or self._problem(target)
        if problem:
            self.say(M.MAV_SEVERITY_WARNING, f"Offboard EE target rejected: {problem}")
            return
        self._stream_us = now_us
        if self.task != "stream":
            self._start_task("stream", target, now_us, switch=False)
        else:
            self._task_target = target
            if self.offboard.active:
                self._set_ee(target)

    # -- tasks: the end-effector under the companion's control ---------------------------------
    def _hold_setpoint(self) -> Setpoint:
        st = self.fc.state
        return Setpoint(st.pos_ned_m, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), st.yaw_rad, 0.0)

    def _start_task(self, kind: str, target: EeTarget, now_us: int, switch: bool = True) -> None:
        self.task = kind
        self._task_target = target
        self._within_since = None
        if not self.offboard.streaming:
            self._hold_body()
            self.offboard.engage(now_us, self._hold_setpoint(), switch=switch)
        if self.offboard.active:
            self._set_ee(target)

    def _set_ee(self, target: EeTarget) -> None:
        self.bus.trajectory_setpoint = None
        self.bus.ee_target = target

    def _hold_body(self) -> None:
        st = self.fc.state
        if st is not None:
            self.bus.trajectory_setpoint = TrajectorySetpoint(st.time_us, tuple(st.pos_ned_m), (0.0, 0.0, 0.0),
                                                          yaw_rad=st.yaw_rad)
        self.bus.ee_target = None

    def _end_task(self, why: str = "") -> None:
        if why:
            self.say(M.MAV_SEVERITY_WARNING, f"Companion: {why}")
        self.task = None
        self._task_target = None
        self._mission_seq = None
        self._mission_phase = ""
        self.offboard.release()
        self._hold_body()

    def _update_tasks(self, now_us: int) -> None:
        ob = self.offboard
        if self.task is not None and ob.phase == "lost" and self._mission_phase != "finishing":
            self._end_task(f"offboard ended, {ob.reason}")
        if self.task is not None and ob.active and self.bus.ee_target is None and self._task_target is not None:
            self._set_ee(self._task_target)  # OFFBOARD is on: CLIK takes the end-effector there
        if self.task == "stream" and now_us - self._stream_us > EE_STREAM_TIMEOUT_US:
            self._end_task()  # the ground's stream stopped: so do the setpoints (PX4's offboard-loss failsafe)
        self._mission(now_us)
        if self.timeline and self._flying() is None:
            if self._timeline_t0 is None:
                self._timeline_t0 = now_us
            while self.timeline and now_us - self._timeline_t0 >= self.timeline[0].time_s * 1e6:
                # A scenario is a simulation start: its targets are flown as given, without the
                # ground station's target checks (as the autopilot's scenario timeline is).
                target = self.timeline.pop(0).target
                if self.task in (None, "goto"):
                    self._start_task("goto", target, now_us)

    def _mission(self, now_us: int) -> None:
        fc, hb = self.fc, self.fc.heartbeat
        seq = fc.mission_seq
        if self._mission_done_seq is not None and seq != self._mission_done_seq:
            self._mission_done_seq = None
        if self.task is None and hb is not None and hb.armed and hb.mission and seq in self.proxy.items \
                and seq != self._mission_done_seq and self._flying() is None:
            it = self.proxy.items[seq]
            target = self._target(it.pos_ned_m, it.pitch_deg, it.yaw_deg)
            problem = self._problem(target)
            if problem:
                self.say(M.MAV_SEVERITY_WARNING, f"Mission item {seq} skipped: {problem}")
                self._mission_done_seq = seq
                return
            self._start_task("mission", target, now_us)
            self._mission_seq, self._mission_phase = seq, "going"
            self.say(M.MAV_SEVERITY_INFO, f"Companion: end-effector mission item {seq}")
            return
        if self.task != "mission":
            return
        it = self.proxy.items.get(self._mission_seq)
        if it is None or (seq != self._mission_seq and self._mission_phase != "finishing"):
            self._end_task("mission item gone")
            return
        if self._mission_phase == "going" and self.offboard.active:
            ee = self._ee_position()
            radius = it.radius_m if it.radius_m > 0 else self.params["EE_ACC_RAD"]
            if ee is None or math.dist(ee, self._task_target.pos_ned_m) > radius:
                self._within_since = None
            elif self._within_since is None:
                self._within_since = now_us
            elif now_us - self._within_since >= WITHIN_US:
                self._mission_phase, self._hold_until = "holding", now_us + int(it.hold_s * 1e6)
        elif self._mission_phase == "holding" and now_us >= self._hold_until:
            self._send_local(M.MAVLink_mission_item_reached_message(seq=self._mission_seq))
            nxt = self._mission_seq + 1
            self._finish_cmds = [fc.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, (nxt, 0, 0, 0, 0, 0, 0), now_us)]
            self._mission_phase = "finishing"
            # The item is done: no target any more (END_EFFECTOR_STATE error NaN); the last setpoint
            # (where CLIK left the body) is streamed until AUTO.MISSION is asked for.
            self._task_target = None
            self.bus.ee_target = None
            self._hold_body()
        elif self._mission_phase == "finishing":
            cmd = self._finish_cmds[-1]
            if not cmd.done:
                return
            if cmd.error:
                self._mission_done_seq = self._mission_seq
                self._end_task(f"could not hand the mission back: {cmd.error}")
                return
            if cmd.command == M.MAV_CMD_DO_SET_MISSION_CURRENT:
                self._finish_cmds.append(fc.set_mode(PX4_MAIN_AUTO, PX4_AUTO_MISSION, now_us))
                self.offboard.release()  # leaving OFFBOARD on purpose: not a loss
                return
            self._mission_done_seq = self._mission_seq
            self.task, self._task_target, self._mission_seq, self._mission_phase = None, None, None, ""
            self.offboard.release()

    def _ee_position(self):
        st, js = self.fc.state, self.bus.joints
        if st is None or js is None:
            return None
        return _ee_pos(st, js, self.geom)

    # -- control ------------------------------------------------------------------------------
    def servo_cycle(self, now_us: int, q_rad, qdot_rad_s) -> tuple[float, float]:
        """One joint-loop cycle (eq. 19) on fresh servo readings; returns the joint torques (N m)."""
        self.now_us = max(self.now_us, now_us)
        self.joint_cycles += 1
        self.bus.joints = JointState(now_us, (q_rad[0], q_rad[1]), (qdot_rad_s[0], qdot_rad_s[1]))
        self.bus.state = self.fc.state
        hb = self.fc.heartbeat
        armed = bool(self.fc.alive and hb is not None and hb.armed)
        if armed and not self._armed:  # armed: stow the arm, as the onboard commander does
            self.bus.joint_target = (self.params["AM_STOW_Q1"], self.params["AM_STOW_Q2"])
            self._hold_body()
        self._armed = armed
        if self.bus.reference is None and self.bus.state is not None:
            self._hold_body()
            self._run_clik(now_us)
        if not armed or self.bus.reference is None:
            self.bus.joint_tau_nm = (0.0, 0.0)
            return (0.0, 0.0)
        self.joint.run(now_us, 0.0)
        return self.bus.joint_tau_nm

    def _run_clik(self, now_us: int) -> None:
        st = self.fc.state
        if st is None or self.bus.joints is None:
            return
        self.bus.state = st
        dt = self.clik_period_us * 1e-6 if self._last_clik_us is None else min((now_us - self._last_clik_us) * 1e-6, 0.1)
        self._last_clik_us = now_us
        if self.bus.trajectory_setpoint is None and self.bus.ee_target is None:
            self._hold_body()
        self.reference.run(now_us, dt)
        ref = self.bus.reference
        if ref is None or not self.offboard.streaming or self.bus.ee_target is None:
            self._prev_ref = None
            return
        yaw_rate = 0.0
        if self._prev_ref is not None and dt > 0:
            yaw_rate = math.remainder(ref.yaw_rad - self._prev_ref.yaw_rad, 2 * math.pi) / dt
        self._prev_ref = ref
        ff = self.params["CLIK_VEL_FF"]
        self.offboard.setpoint = Setpoint(ref.pos_ned_m, tuple(ff * v for v in ref.vel_ned_m_s), NO_ACC,
                                          ref.yaw_rad, yaw_rate)

    # -- outgoing ------------------------------------------------------------------------------
    def poll(self, now_us: int) -> dict[str, bytes]:
        self.now_us = max(self.now_us, now_us)
        for text in self.fc.events:
            self.say(M.MAV_SEVERITY_INFO if "connected" in text or "regained" in text else M.MAV_SEVERITY_WARNING,
                     f"Companion: {text}")
        self.fc.events.clear()
        if now_us >= self._next_clik_us:
            self._next_clik_us = now_us + self.clik_period_us
            self._run_clik(now_us)
        self._update_tasks(now_us)
        fc_out = self.fc.poll(now_us) + self.offboard.poll(now_us)
        for m in fc_out:
            self._out["fc"].append(self.local.pack(m))
        if now_us >= self._next_hb_us:
            self._next_hb_us = now_us + HEARTBEAT_US
            status = M.MAV_STATE_ACTIVE if self.task else M.MAV_STATE_STANDBY
            self._send_local(M.MAVLink_heartbeat_message(type=M.MAV_TYPE_ONBOARD_CONTROLLER,
                                                         autopilot=M.MAV_AUTOPILOT_INVALID, base_mode=0, custom_mode=0,
                                                         system_status=status, mavlink_version=3))
        if now_us >= self._next_ee_us and self.fc.state is not None and self.bus.joints is not None:
            self._next_ee_us = now_us + EE_STATE_US
            self.bus.state = self.fc.state
            for build in (self._telemetry.end_effector_state, self._telemetry.arm_joint_state):
                m = build(now_us)
                if m is not None:
                    self._send_local(m)
        for m in self.param_service.poll(now_us):
            self._send_local(m)
        out = {k: b"".join(v) for k, v in self._out.items() if v}
        self._out = {n: [] for n in self.links}
        return out


def _ee_pos(st, js, geom):
    from autopilot.kinematics import ee_pose, quat_to_rot

    p, _ = ee_pose(st.pos_ned_m, quat_to_rot(st.q_wxyz), js.q_rad, geom)
    return (float(p[0]), float(p[1]), float(p[2]))
