"""The arm's servos from the companion: ROBOTIS Dynamixel Protocol 2.0 through ROBOTIS' `dynamixel-sdk`.

Why Dynamixel Protocol 2.0: it is the servo bus of most research arms at this size (X-series:
current, position and current-based position modes on one half-duplex TTL/RS-485 bus), its vendor
SDK is on PyPI and speaks the bus from any USB adapter (U2D2), and its current mode is the torque
input eq. (19) needs; a bus master written against it drives real servos unchanged.

    arm = DynamixelArm(device, baud=1_000_000, ids=(1, 2), tau_max_nm=2.5)
    arm.open()                          ping, check the models, torque off, current mode, return
                                        delay 0, Current Limit for tau_max_nm, torque on
    arm.request_state()                 a SYNC_READ of Realtime Tick .. Present Position (120..135)
    st = arm.read_state()               when the port is readable: ServoState (tick, q, qdot, current)
    arm.write_torques((tau1, tau2))     a SYNC_WRITE of Goal Current (102)
    arm.close()                         torque off

Units (X-series e-manual): position 4096 counts per turn, 2048 = joint angle 0 (links forward;
set Homing Offset on the real arm so that it is), positive = the joint's positive direction
(Drive Mode 0); velocity 0.229 rpm; current 2.69 mA; torque = Kt * current with the model's stall
point (XM430-W350: 4.1 N m at 2.3 A). Joint k is servo ids[k].

`SelectPortHandler`: the SDK's port polls a non-blocking serial port in a busy loop while it waits
for a status packet; this one sleeps in select() until bytes arrive or the packet times out (the
companion shares its cores with the rest of the vehicle), and `min_timeout_ms` lengthens the SDK's
packet timeout (lockstep SITL: the simulated servos answer at the plant's pace).
"""

from __future__ import annotations

import math
import select
from dataclasses import dataclass
from typing import NamedTuple

from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, GroupSyncWrite, PacketHandler, PortHandler

ADDR_OPERATING_MODE, ADDR_RETURN_DELAY, ADDR_CURRENT_LIMIT, ADDR_TORQUE_ENABLE = 11, 9, 38, 64
ADDR_GOAL_CURRENT, ADDR_STATE, STATE_LEN = 102, 120, 16  # Realtime Tick (120) .. Present Position (132..135)
MODE_CURRENT = 0
COUNTS_PER_REV, CENTER_COUNT = 4096, 2048
RPM_PER_UNIT, CURRENT_UNIT_A = 0.229, 2.69e-3


@dataclass(frozen=True)
class ServoModel:
    name: str
    kt_nm_per_a: float
    current_limit_max: int


# X-series with current control (model number: e-manual), Kt from each one's stall point.
MODELS = {
    1020: ServoModel("XM430-W350", 4.1 / 2.3, 1193),
    1030: ServoModel("XM430-W210", 3.0 / 2.3, 1193),
    1120: ServoModel("XM540-W270", 10.6 / 4.4, 2047),
    1130: ServoModel("XM540-W150", 7.3 / 4.4, 2047),
}


class ServoState(NamedTuple):
    tick_ms: int  # Realtime Tick of the first servo (0..32767)
    q_rad: tuple[float, float]
    qdot_rad_s: tuple[float, float]
    current_a: tuple[float, float]


class ServoError(RuntimeError):
    pass


def counts_to_rad(pos: int) -> float:
    return (pos - CENTER_COUNT) * 2.0 * math.pi / COUNTS_PER_REV


def units_to_rad_s(vel: int) -> float:
    return vel * RPM_PER_UNIT * 2.0 * math.pi / 60.0


def torque_to_current_units(tau_nm: float, model: ServoModel, limit: int) -> int:
    """Goal Current for a torque, clamped to the Current Limit (a NaN torque gives 0)."""
    if tau_nm != tau_nm:
        return 0
    u = int(round(tau_nm / (model.kt_nm_per_a * CURRENT_UNIT_A)))
    return max(-limit, min(limit, u))


def _signed(v: int, bits: int) -> int:
    return v - (1 << bits) if v >= 1 << (bits - 1) else v


class SelectPortHandler(PortHandler):
    def __init__(self, port_name: str, min_timeout_ms: float = 0.0):
        super().__init__(port_name)
        self.min_timeout_ms = min_timeout_ms

    def setPacketTimeout(self, packet_length):  # noqa: N802 - the SDK's name
        super().setPacketTimeout(packet_length)
        self.packet_timeout = max(self.packet_timeout, self.min_timeout_ms)

    def setPacketTimeoutMillis(self, msec):  # noqa: N802
        super().setPacketTimeoutMillis(max(msec, self.min_timeout_ms))

    def readPort(self, length):  # noqa: N802
        if self.ser.in_waiting == 0:
            left_ms = self.packet_timeout - self.getTimeSinceStart()
            if left_ms > 0:
                select.select([self.ser.fileno()], [], [], left_ms / 1000.0)
        return self.ser.read(length)


class DynamixelArm:
    def __init__(self, device: str, baud: int = 1_000_000, ids: tuple[int, int] = (1, 2), tau_max_nm: float = 2.5,
                 min_timeout_ms: float = 0.0):
        self.device, self.baud, self.ids, self.tau_max_nm = device, baud, tuple(ids), tau_max_nm
        self.port = SelectPortHandler(device, min_timeout_ms)
        self.ph = PacketHandler(2.0)
        self.models: dict[int, ServoModel] = {}
        self.limits: dict[int, int] = {}
        self._read = GroupSyncRead(self.port, self.ph, ADDR_STATE, STATE_LEN)
        self._write = GroupSyncWrite(self.port, self.ph, ADDR_GOAL_CURRENT, 2)
        self.requested = False
        self.rx_errors = 0
        self.cycles = 0

    def fileno(self) -> int:
        return self.port.ser.fileno()

    def _check(self, what: str, dxl_id: int, result: int, error: int) -> None:
        if result != COMM_SUCCESS:
            raise ServoError(f"servo {dxl_id}: {what}: {self.ph.getTxRxResult(result)}")
        if error:
            raise ServoError(f"servo {dxl_id}: {what}: {self.ph.getRxPacketError(error)}")

    def open(self) -> None:
        try:
            ok = self.port.openPort() and self.port.setBaudRate(self.baud)
        except Exception as e:  # pyserial's SerialException: missing device, no permission, busy
            raise ServoError(f"cannot open the servo bus {self.device}: {e}") from None
        if not ok:
            raise ServoError(f"cannot open the servo bus {self.device} at {self.baud} baud")
        for i in self.ids:
            number, result, error = self.ph.ping(self.port, i)
            if result != COMM_SUCCESS:
                raise ServoError(f"servo {i} does not answer on {self.device} at {self.baud} baud "
                                 f"({self.ph.getTxRxResult(result)}): check the id, the baud rate and the power")
            model = MODELS.get(number)
            if model is None:
                raise ServoError(f"servo {i}: model number {number} has no current control mode known here "
                                 f"(supported: {', '.join(m.name for m in MODELS.values())})")
            self.models[i] = model
            self._check("torque off", i, *self.ph.write1ByteTxRx(self.port, i, ADDR_TORQUE_ENABLE, 0))
            self._check("current mode", i, *self.ph.write1ByteTxRx(self.port, i, ADDR_OPERATING_MODE, MODE_CURRENT))
            self._check("return delay 0", i, *self.ph.write1ByteTxRx(self.port, i, ADDR_RETURN_DELAY, 0))
            limit = min(model.current_limit_max,
                        int(math.ceil(self.tau_max_nm / (model.kt_nm_per_a * CURRENT_UNIT_A))))
            self._check("current limit", i, *self.ph.write2ByteTxRx(self.port, i, ADDR_CURRENT_LIMIT, limit))
            self.limits[i] = limit
            self._check("torque on", i, *self.ph.write1ByteTxRx(self.port, i, ADDR_TORQUE_ENABLE, 1))
            self._read.addParam(i)

    def request_state(self) -> None:
        self._read.txPacket()
        self.requested = True

    def read_state(self) -> ServoState | None:
        """The reply to `request_state` (None on a timeout or a corrupt reply: ask again)."""
        self.requested = False
        if self._read.rxPacket() != COMM_SUCCESS:
            self.rx_errors += 1
            return None
        g = self._read
        ticks, q, qd, cur = [], [], [], []
        for i in self.ids:
            if not g.isAvailable(i, ADDR_STATE, STATE_LEN):
                self.rx_errors += 1
                return None
            ticks.append(g.getData(i, ADDR_STATE, 2))
            cur.append(_signed(g.getData(i, 126, 2), 16) * CURRENT_UNIT_A)
            qd.append(units_to_rad_s(_signed(g.getData(i, 128, 4), 32)))
            q.append(counts_to_rad(_signed(g.getData(i, 132, 4), 32)))
        self.cycles += 1
        return ServoState(ticks[0], (q[0], q[1]), (qd[0], qd[1]), (cur[0], cur[1]))

    def write_torques(self, tau_nm) -> None:
        w = self._write
        w.clearParam()
        for i, tau in zip(self.ids, tau_nm):
            u = torque_to_current_units(tau, self.models[i], self.limits[i]) & 0xFFFF
            w.addParam(i, [u & 0xFF, u >> 8])
        w.txPacket()

    def close(self) -> None:
        if self.port.is_open:
            for i in self.models:
                try:
                    self.ph.write1ByteTxOnly(self.port, i, ADDR_TORQUE_ENABLE, 0)
                except Exception:  # noqa: BLE001 - the bus may be gone already; nothing to do
                    pass
            try:
                self.port.closePort()
            except OSError:
                pass
