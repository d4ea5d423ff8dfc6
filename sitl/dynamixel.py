"""The arm's servos as the plant exposes them: Dynamixel Protocol 2.0 slaves on one bus. Sans-IO.

Two ROBOTIS XM430-W350 (firmware 2.0 control table, e-manual "XM430-W350"), ids 1 and 2 for joints
1 and 2, so that the companion drives them exactly as it would drive the real ones, through
ROBOTIS' own `dynamixel-sdk`:

    bus = ServoBus()
    bus.feed(bytes_from_master); out = bus.take_output()   instruction packets in, status packets out
    bus.publish(time_us, q_rad, qdot_rad_s)                the plant's joint state at a sample
    tau = bus.torques_nm()                                 joint torques over the next step
    bus.waiting_for_command()                              lockstep: the master has not answered this sample yet

Protocol (checked against the SDK in tests/sitl/test_dynamixel.py): header FF FF FD 00, id,
length, instruction, parameters, CRC-16 (polynomial 0x8005, fastcrc's `umts`), byte stuffing
(FF FF FD -> FF FF FD FD) in both directions. Instructions: PING, READ, WRITE, REG_WRITE, ACTION,
SYNC_READ, SYNC_WRITE, REBOOT. Anything else -> status with Instruction Error; a bad CRC -> CRC
Error; a length that does not match the instruction -> Data Length Error; an address outside the
table or a write to a read-only item -> Access Error; a value outside the item's range (Goal
Current beyond Current Limit, an Operating Mode that does not exist) -> Data Limit Error; an
EEPROM write while Torque Enable = 1 -> Access Error (the servo's rule). Broadcast instructions
(id 254) get no status, except PING and SYNC_READ; Status Return Level 0/1 silences the others.

Servo model (documented choices where the e-manual gives no number):
- Operating Mode 0 (current control): torque = Kt * clamp(Goal Current, +-Current Limit) with
  Kt = 4.1 N m / 2.3 A (the stall point of the datasheet) and the current unit 2.69 mA.
- Operating Mode 3 (position control): the servo's own PD on Goal Position within the position
  limits, from Position P/D Gain (KPP = P / 128 and KPD = D / 16 in PWM counts per count, read here
  as current units per count), limited by Current Limit.
- Present Position 4096 counts per turn, 2048 = joint angle 0 (links forward), positive = the
  joint's positive direction (Drive Mode 0); Present Velocity in 0.229 rpm; Realtime Tick the
  sample time in ms modulo 32768.
- Torque Enable 0: no torque (the arm hangs).

Timing: every packet costs its wire time at the servo's Baud Rate (10 bits per byte) plus the
Return Delay Time before each status packet. A sample's transactions that do not fit in one step
are a bus overrun: the goal written in that cycle takes effect one step late (counted).

Lockstep (the servo-bus analogue of the simulator API's): after the master's first goal write the
plant waits, each step, for the goal of the current sample; a read of the present values that
arrives after this sample's goal was written is answered only at the next sample, so the master's
loop runs once per step in simulated time whatever the wall-clock speed. Real servos answer at once;
the wait is the simulator's, as PX4's lockstep is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from fastcrc import crc16

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
INST_PING, INST_READ, INST_WRITE, INST_REG_WRITE, INST_ACTION = 0x01, 0x02, 0x03, 0x04, 0x05
INST_REBOOT, INST_STATUS, INST_SYNC_READ, INST_SYNC_WRITE = 0x08, 0x55, 0x82, 0x83
ERR_RESULT_FAIL, ERR_INSTRUCTION, ERR_CRC, ERR_DATA_RANGE, ERR_DATA_LENGTH, ERR_DATA_LIMIT, ERR_ACCESS = range(1, 8)

BAUD_RATES = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000, 6: 4_000_000, 7: 4_500_000}
OPERATING_MODES = (0, 1, 3, 4, 5, 16)
MODE_CURRENT, MODE_POSITION = 0, 3
EEPROM_END = 64  # items below this address are EEPROM: writable only with the torque off

COUNTS_PER_REV = 4096
RAD_PER_COUNT = 2.0 * math.pi / COUNTS_PER_REV
CENTER_COUNT = 2048
RPM_PER_UNIT = 0.229
CURRENT_UNIT_A = 2.69e-3
KT_NM_PER_A = 4.1 / 2.3


@dataclass(frozen=True)
class Item:
    """One control-table item: address, size in bytes, access, default, range (signed if min < 0)."""

    name: str
    address: int
    size: int
    access: str  # "R" or "RW"
    default: int
    min: int = 0
    max: int = 0

    @property
    def signed(self) -> bool:
        return self.min < 0


# XM430-W350 (model number 1020), protocol 2.0 firmware: the items a controller uses.
XM430_W350: tuple[Item, ...] = (
    Item("Model Number", 0, 2, "R", 1020),
    Item("Model Information", 2, 4, "R", 0),
    Item("Firmware Version", 6, 1, "R", 48),
    Item("ID", 7, 1, "RW", 1, 0, 252),
    Item("Baud Rate", 8, 1, "RW", 3, 0, 7),
    Item("Return Delay Time", 9, 1, "RW", 250, 0, 254),
    Item("Drive Mode", 10, 1, "RW", 0, 0, 13),
    Item("Operating Mode", 11, 1, "RW", 3, 0, 16),
    Item("Secondary ID", 12, 1, "RW", 255, 0, 255),
    Item("Protocol Type", 13, 1, "RW", 2, 1, 2),
    Item("Homing Offset", 20, 4, "RW", 0, -1_044_479, 1_044_479),
    Item("Moving Threshold", 24, 4, "RW", 10, 0, 1023),
    Item("Temperature Limit", 31, 1, "RW", 80, 0, 100),
    Item("Max Voltage Limit", 32, 2, "RW", 160, 95, 160),
    Item("Min Voltage Limit", 34, 2, "RW", 95, 95, 160),
    Item("PWM Limit", 36, 2, "RW", 885, 0, 885),
    Item("Current Limit", 38, 2, "RW", 1193, 0, 1193),
    Item("Velocity Limit", 44, 4, "RW", 200, 0, 1023),
    Item("Max Position Limit", 48, 4, "RW", 4095, 0, 4095),
    Item("Min Position Limit", 52, 4, "RW", 0, 0, 4095),
    Item("Shutdown", 63, 1, "RW", 52, 0, 255),
    Item("Torque Enable", 64, 1, "RW", 0, 0, 1),
    Item("LED", 65, 1, "RW", 0, 0, 1),
    Item("Status Return Level", 68, 1, "RW", 2, 0, 2),
    Item("Registered Instruction", 69, 1, "R", 0),
    Item("Hardware Error Status", 70, 1, "R", 0),
    Item("Velocity I Gain", 76, 2, "RW", 1920, 0, 16383),
    Item("Velocity P Gain", 78, 2, "RW", 100, 0, 16383),
    Item("Position D Gain", 80, 2, "RW", 0, 0, 16383),
    Item("Position I Gain", 82, 2, "RW", 0, 0, 16383),
    Item("Position P Gain", 84, 2, "RW", 800, 0, 16383),
    Item("Bus Watchdog", 98, 1, "RW", 0, 0, 127),
    Item("Goal PWM", 100, 2, "RW", 0, -885, 885),
    Item("Goal Current", 102, 2, "RW", 0, -1193, 1193),
    Item("Goal Velocity", 104, 4, "RW", 0, -200, 200),
    Item("Profile Acceleration", 108, 4, "RW", 0, 0, 32767),
    Item("Profile Velocity", 112, 4, "RW", 0, 0, 32767),
    Item("Goal Position", 116, 4, "RW", 2048, 0, 4095),
    Item("Realtime Tick", 120, 2, "R", 0),
    Item("Moving", 122, 1, "R", 0),
    Item("Moving Status", 123, 1, "R", 0),
    Item("Present PWM", 124, 2, "R", 0, -885, 885),
    Item("Present Current", 126, 2, "R", 0, -1193, 1193),
    Item("Present Velocity", 128, 4, "R", 0, -(2 ** 31), 2 ** 31 - 1),
    Item("Present Position", 132, 4, "R", 2048, -(2 ** 31), 2 ** 31 - 1),
    Item("Present Input Voltage", 144, 2, "R", 120),
    Item("Present Temperature", 146, 1, "R", 35),
)
TABLE_SIZE = 147
ITEMS = {it.name: it for it in XM430_W350}
_BY_ADDRESS = {it.address: it for it in XM430_W350}
GOAL_ITEMS = ("Goal Current", "Goal Position", "Goal PWM", "Goal Velocity")
MAX_MISSES = 5  # lockstep timeouts in a row after which the bus master counts as gone


def crc(data: bytes) -> int:
    return crc16.umts(bytes(data))


def stuff(body: bytes) -> bytes:
    """Byte stuffing of everything after the header: FF FF FD -> FF FF FD FD."""
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    out = bytearray()
    i = 0
    while i < len(body):
        b = body[i]
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF and i + 1 < len(body) \
                and body[i + 1] == 0xFD:
            i += 1  # skip the stuffed copy
        i += 1
    return bytes(out)


def status_packet(dxl_id: int, error: int, params: bytes = b"") -> bytes:
    """A complete status packet (stuffed, with CRC)."""
    body = stuff(bytes((INST_STATUS, error)) + params)
    n = len(body) + 2
    pkt = HEADER + bytes((dxl_id, n & 0xFF, n >> 8)) + body
    c = crc(pkt)
    return pkt + bytes((c & 0xFF, c >> 8))


class Servo:
    """One servo's control table and the physics-facing part of its firmware."""

    def __init__(self, dxl_id: int):
        self.table = bytearray(TABLE_SIZE)
        for it in XM430_W350:
            self._put(it, it.default)
        self._put(ITEMS["ID"], dxl_id)
        self.registered: list[tuple[int, bytes]] = []
        self.tau_nm = 0.0

    # -- table access -------------------------------------------------------------------------
    def _put(self, it: Item, value: int) -> None:
        self.table[it.address:it.address + it.size] = int(value).to_bytes(it.size, "little", signed=it.signed)

    def get(self, name: str) -> int:
        it = ITEMS[name]
        return int.from_bytes(self.table[it.address:it.address + it.size], "little", signed=it.signed)

    @property
    def id(self) -> int:
        return self.table[7]

    def read(self, address: int, length: int) -> tuple[int, bytes]:
        if length <= 0 or address < 0 or address + length > TABLE_SIZE:
            return ERR_ACCESS, b""
        return 0, bytes(self.table[address:address + length])

    def check_write(self, address: int, data: bytes) -> int:
        """The error a write would get (0 = it may be applied)."""
        end = address + len(data)
        if not data or address < 0 or end > TABLE_SIZE:
            return ERR_ACCESS
        torque_on = self.table[64] == 1
        a = address
        while a < end:
            it = _BY_ADDRESS.get(a)
            if it is None or a + it.size > end:
                return ERR_ACCESS  # a gap in the table or half an item
            if it.access != "RW" or (torque_on and it.address < EEPROM_END):
                return ERR_ACCESS
            v = int.from_bytes(data[a - address:a - address + it.size], "little", signed=it.signed)
            if not (it.min <= v <= it.max) or not self._allowed(it, v):
                return ERR_DATA_LIMIT
            a += it.size
        return 0

    def _allowed(self, it: Item, v: int) -> bool:
        if it.name == "Operating Mode":
            return v in OPERATING_MODES
        if it.name == "Goal Current":
            return abs(v) <= self.get("Current Limit")
        if it.name == "Goal Position":
            return self.get("Min Position Limit") <= v <= self.get("Max Position Limit")
        return True

    def write(self, address: int, data: bytes) -> int:
        err = self.check_write(address, data)
        if not err:
            self.table[address:address + len(data)] = data
        return err

    # -- firmware ------------------------------------------------------------------------------
    def publish(self, time_us: int, q_rad: float, qdot_rad_s: float) -> None:
        pos = CENTER_COUNT + int(round(q_rad / RAD_PER_COUNT)) + self.get("Homing Offset")
        vel = int(round(qdot_rad_s * 60.0 / (2.0 * math.pi) / RPM_PER_UNIT))
        self._put(ITEMS["Present Position"], pos)
        self._put(ITEMS["Present Velocity"], vel)
        self._put(ITEMS["Realtime Tick"], (time_us // 1000) % 32768)
        self._put(ITEMS["Moving"], int(abs(vel) > self.get("Moving Threshold")))

    def command_torque(self) -> float:
        """The joint torque the servo produces now, from its mode and goal (N m)."""
        if self.table[64] != 1:
            self._put(ITEMS["Present Current"], 0)
            return 0.0
        limit = self.get("Current Limit")
        mode = self.get("Operating Mode")
        if mode == MODE_CURRENT:
            cur = self.get("Goal Current")
        elif mode == MODE_POSITION:
            e = self.get("Goal Position") - self.get("Present Position")
            kpp, kpd = self.get("Position P Gain") / 128.0, self.get("Position D Gain") / 16.0
            cur = kpp * e - kpd * self.get("Present Velocity")
        else:  # velocity, extended position, PWM: not modelled, the servo gives no torque
            cur = 0.0
        cur = max(-limit, min(limit, int(round(cur))))
        self._put(ITEMS["Present Current"], cur)
        return KT_NM_PER_A * CURRENT_UNIT_A * cur


@dataclass
class BusStats:
    instructions: int = 0
    status_packets: int = 0
    crc_errors: int = 0
    bad_bytes: int = 0
    goal_writes: int = 0
    held_reads: int = 0
    overruns: int = 0
    misses: int = 0
    wire_us_max: float = 0.0
    by_instruction: dict[int, int] = field(default_factory=dict)


class ServoBus:
    def __init__(self, ids=(1, 2), step_us: int = 2000, lockstep: bool = True):
        self.servos = {i: Servo(i) for i in ids}
        self.order = tuple(ids)  # joint k is driven by servo order[k]
        self.step_us = step_us
        self.lockstep = lockstep
        self.stats = BusStats()
        self._buf = bytearray()
        self._out: list[bytes] = []
        self._held: list[bytes] = []
        self.sample_seq = 0
        self.written_seq = -1
        self.engaged = False  # lockstep waits once the master has written a goal
        self._misses_in_row = 0
        self._wire_us = 0.0
        self._late = False
        self._tau = (0.0, 0.0)
        self._pending_tau: tuple[float, float] | None = None

    # -- plant side ---------------------------------------------------------------------------
    def publish(self, time_us: int, q_rad, qdot_rad_s) -> None:
        for k, i in enumerate(self.order):
            self.servos[i].publish(time_us, q_rad[k], qdot_rad_s[k])
        if self._pending_tau is not None:  # an overrun cycle's goal takes effect now, one step late
            self._tau, self._pending_tau = self._pending_tau, None
        self.sample_seq += 1
        self._wire_us = 0.0
        held, self._held = self._held, []
        for pkt in held:
            self._handle(pkt)

    def waiting_for_command(self) -> bool:
        return self.lockstep and self.engaged and self.written_seq < self.sample_seq

    def missed(self) -> None:
        """The plant stopped waiting for this sample's goal and steps on with the last one. A master
        that is only late (a loaded machine) is waited for again at the next step, as the simulator
        API waits for every reply; after MAX_MISSES in a row it counts as gone and the plant waits
        no more until it writes again (a stopped companion must not slow the simulation down)."""
        self.stats.misses += 1
        self._misses_in_row += 1
        if self._misses_in_row >= MAX_MISSES:
            self.engaged = False

    def torques_nm(self) -> tuple[float, float]:
        """Joint torques over the next step. Position mode closes its loop inside the servo at every
        sample; current mode holds the last goal."""
        if self._pending_tau is None and any(s.get("Operating Mode") == MODE_POSITION for s in self.servos.values()):
            self._tau = tuple(self.servos[i].command_torque() for i in self.order)
        return self._tau

    def _update_torques(self) -> None:
        tau = tuple(self.servos[i].command_torque() for i in self.order)
        if self._late:
            self._pending_tau = tau
        else:
            self._tau = tau

    # -- master side --------------------------------------------------------------------------
    def feed(self, data: bytes) -> None:
        self._buf += data
        buf = self._buf
        while True:
            start = buf.find(HEADER)
            if start < 0:
                keep = 3 if buf[-3:] == HEADER[:3] else (2 if buf[-2:] == HEADER[:2] else (1 if buf[-1:] == b"\xff" else 0))
                self.stats.bad_bytes += len(buf) - keep
                del buf[:len(buf) - keep]
                return
            if start:
                self.stats.bad_bytes += start
                del buf[:start]
            if len(buf) < 7:
                return
            n = buf[5] | (buf[6] << 8)
            if n < 3 or n > 1024:
                self.stats.bad_bytes += 1
                del buf[:1]
                continue
            if len(buf) < 7 + n:
                return
            pkt = bytes(buf[:7 + n])
            del buf[:7 + n]
            self._handle(pkt)

    def take_output(self) -> bytes:
        out, self._out = b"".join(self._out), []
        return out

    def _reply(self, servo: Servo, error: int, params: bytes = b"", always: bool = False) -> None:
        level = servo.get("Status Return Level")
        if not always and level < 2:
            return
        pkt = status_packet(servo.id, error, params)
        self._out.append(pkt)
        self.stats.status_packets += 1
        self._account(len(pkt), servo.get("Return Delay Time") * 2.0)

    def _account(self, nbytes: int, delay_us: float = 0.0) -> None:
        any_servo = next(iter(self.servos.values()))
        baud = BAUD_RATES.get(any_servo.get("Baud Rate"), 57600)
        self._wire_us += nbytes * 10.0 * 1e6 / baud + delay_us
        if self.engaged:  # the set-up traffic before the first goal is no control cycle
            self.stats.wire_us_max = max(self.stats.wire_us_max, self._wire_us)

    def _handle(self, pkt: bytes) -> None:
        dxl_id, inst = pkt[4], pkt[7]
        if crc(pkt[:-2]) != (pkt[-2] | (pkt[-1] << 8)):
            self.stats.crc_errors += 1
            if dxl_id in self.servos:
                self._reply(self.servos[dxl_id], ERR_CRC, always=True)
            return
        is_read = inst in (INST_READ, INST_SYNC_READ)
        if is_read and self.lockstep and self.engaged and self.written_seq >= self.sample_seq:
            self._held.append(pkt)  # this sample's goal is in: answer with the next sample
            self.stats.held_reads += 1
            return
        self.stats.instructions += 1
        self.stats.by_instruction[inst] = self.stats.by_instruction.get(inst, 0) + 1
        self._account(len(pkt))
        params = unstuff(pkt[8:-2])
        targets = list(self.servos.values()) if dxl_id == BROADCAST_ID else (
            [self.servos[dxl_id]] if dxl_id in self.servos else [])
        if not targets:
            return
        broadcast = dxl_id == BROADCAST_ID
        if inst == INST_PING:
            for s in targets:
                self._reply(s, 0, self.servos[s.id].read(0, 2)[1] + bytes((s.get("Firmware Version"),)), always=True)
        elif inst == INST_READ:
            if broadcast:
                return
            s = targets[0]
            if len(params) != 4:
                self._reply(s, ERR_DATA_LENGTH, always=True)
                return
            err, data = s.read(params[0] | (params[1] << 8), params[2] | (params[3] << 8))
            self._reply(s, err, data, always=True)
        elif inst in (INST_WRITE, INST_REG_WRITE):
            for s in targets:
                if len(params) < 3:
                    err = ERR_DATA_LENGTH
                else:
                    addr, data = params[0] | (params[1] << 8), params[2:]
                    if inst == INST_WRITE:
                        err = s.write(addr, data)
                        if not err:
                            self._after_write(addr, len(data))
                    else:
                        err = s.check_write(addr, data)
                        if not err:
                            s.registered.append((addr, data))
                            s.table[69] = 1
                if not broadcast:
                    self._reply(s, err)
        elif inst == INST_ACTION:
            for s in targets:
                for addr, data in s.registered:
                    if not s.write(addr, data):
                        self._after_write(addr, len(data))
                s.registered.clear()
                s.table[69] = 0
                if not broadcast:
                    self._reply(s, 0)
        elif inst == INST_SYNC_READ:
            if not broadcast or len(params) < 5:
                return
            addr, length = params[0] | (params[1] << 8), params[2] | (params[3] << 8)
            for i in params[4:]:  # in the order the master listed them, as the servos answer
                s = self.servos.get(i)
                if s is not None:
                    err, data = s.read(addr, length)
                    self._reply(s, err, data, always=True)
        elif inst == INST_SYNC_WRITE:
            if not broadcast or len(params) < 5:
                return
            addr, length = params[0] | (params[1] << 8), params[2] | (params[3] << 8)
            body = params[4:]
            wrote = False
            for k in range(0, len(body) - length, length + 1):
                s = self.servos.get(body[k])
                if s is not None and not s.write(addr, body[k + 1:k + 1 + length]):
                    wrote = True
            if wrote:
                self._after_write(addr, length)
        elif inst == INST_REBOOT:
            for s in targets:
                s.write(64, b"\x00")
                if not broadcast:
                    self._reply(s, 0)
        else:
            for s in targets:
                if not broadcast:
                    self._reply(s, ERR_INSTRUCTION, always=True)

    def _after_write(self, address: int, length: int) -> None:
        goal = any(address <= ITEMS[n].address < address + length for n in GOAL_ITEMS)
        if goal:  # a goal that comes after the step's time on the wire takes effect a step late
            self._late = self.engaged and self._wire_us > self.step_us
            if self._late:
                self.stats.overruns += 1
            self._update_torques()
        elif address <= 64 < address + length:  # Torque Enable acts at once
            self._late, self._pending_tau = False, None
            self._update_torques()
        if goal:
            self.stats.goal_writes += 1
            self.written_seq = self.sample_seq
            self.engaged = True
            self._misses_in_row = 0
