"""The emulated servos (`sitl.dynamixel`) against ROBOTIS' own dynamixel-sdk, the package real
servos are driven with: its packet handler talks to the sans-IO bus through an in-memory port."""

from __future__ import annotations

import math

import pytest
from dynamixel_sdk import (COMM_RX_TIMEOUT, COMM_SUCCESS, GroupSyncRead, GroupSyncWrite, PacketHandler,
                           Protocol2PacketHandler)

from sitl import dynamixel as dx
from sitl.dynamixel import ServoBus


class BusPort:
    """The SDK's PortHandler interface over a ServoBus (no pty): writes feed the bus, reads take
    its status packets. Everything written and read is kept for checking."""

    def __init__(self, bus: ServoBus):
        self.bus = bus
        self.is_using = False
        self.is_open = True
        self.baudrate = 1_000_000
        self.tx_time_per_byte = 0.01
        self._rx = bytearray()
        self.written: list[bytes] = []
        self.read_bytes = bytearray()
        self._timeouts = 0

    def clearPort(self):  # noqa: N802 - the SDK's interface
        self._rx.clear()

    def writePort(self, packet):  # noqa: N802
        data = bytes(packet)
        self.written.append(data)
        self.bus.feed(data)
        self._rx += self.bus.take_output()
        return len(data)

    def readPort(self, length):  # noqa: N802
        out = bytes(self._rx[:length])
        del self._rx[:length]
        self.read_bytes += out
        return out

    def setPacketTimeout(self, n):  # noqa: N802
        self._timeouts = 0

    def setPacketTimeoutMillis(self, ms):  # noqa: N802
        self._timeouts = 0

    def isPacketTimeout(self):  # noqa: N802
        self._timeouts += 1  # nothing more will come: the bus answered at once or not at all
        return self._timeouts > 2

    def getBaudRate(self):  # noqa: N802
        return self.baudrate


@pytest.fixture
def rig():
    bus = ServoBus(step_us=2000)
    return bus, BusPort(bus), PacketHandler(2.0)


def test_crc_is_the_sdks_and_stuffing_round_trips():
    sdk = Protocol2PacketHandler()
    data = bytes(range(256)) * 2
    assert dx.crc(data) == sdk.updateCRC(0, list(data), len(data))
    body = b"\x55\x00\xff\xff\xfd\x01\xff\xff\xfd"
    assert dx.stuff(body) == b"\x55\x00\xff\xff\xfd\xfd\x01\xff\xff\xfd\xfd"
    assert dx.unstuff(dx.stuff(body)) == body


def test_ping_answers_model_and_firmware_and_nothing_for_absent_ids(rig):
    bus, port, ph = rig
    assert ph.ping(port, 1) == (1020, COMM_SUCCESS, 0)
    assert ph.ping(port, 2)[0] == 1020
    assert ph.ping(port, 3)[1] == COMM_RX_TIMEOUT
    found, result = ph.broadcastPing(port)
    assert result == COMM_SUCCESS and found == {1: [1020, 48], 2: [1020, 48]}


def test_error_replies_as_the_emanual_lists_them(rig):
    bus, port, ph = rig
    assert ph.write1ByteTxRx(port, 1, 11, 0) == (COMM_SUCCESS, 0)  # Operating Mode = current (torque off)
    assert ph.write1ByteTxRx(port, 1, 11, 2)[1] == dx.ERR_DATA_LIMIT  # no mode 2
    assert ph.write1ByteTxRx(port, 1, 64, 1) == (COMM_SUCCESS, 0)  # Torque Enable
    assert ph.write1ByteTxRx(port, 1, 11, 3)[1] == dx.ERR_ACCESS  # EEPROM with the torque on
    assert ph.write2ByteTxRx(port, 1, 132, 5)[1] == dx.ERR_ACCESS  # Present Position is read-only
    assert ph.write2ByteTxRx(port, 1, 102, 1194)[1] == dx.ERR_DATA_LIMIT  # beyond Current Limit 1193
    assert ph.write2ByteTxRx(port, 1, 103, 1)[1] == dx.ERR_ACCESS  # half an item
    data, result, err = ph.readTxRx(port, 1, 140, 20)  # beyond the table
    assert result == COMM_SUCCESS and err == dx.ERR_ACCESS
    # A corrupted CRC gets a CRC Error status; an unknown instruction an Instruction Error.
    pkt = bytearray(b"\xff\xff\xfd\x00\x01\x03\x00\x01\x00\x00")
    c = dx.crc(pkt[:-2])
    pkt[-2:] = bytes(((c & 0xFF) ^ 1, c >> 8))
    bus.feed(bytes(pkt))
    status = bus.take_output()
    assert status[7] == dx.INST_STATUS and status[8] == dx.ERR_CRC
    assert bus.stats.crc_errors == 1
    bus.feed(dx.status_packet(1, 0)[:7] + b"")  # a truncated packet is kept until it completes
    bus._buf.clear()
    body = b"\xff\xff\xfd\x00\x01\x03\x00\x77"
    c = dx.crc(body)
    bus.feed(body + bytes((c & 0xFF, c >> 8)))
    assert bus.take_output()[8] == dx.ERR_INSTRUCTION


def test_current_mode_torque_position_and_velocity_units(rig):
    bus, port, ph = rig
    for i in (1, 2):
        ph.write1ByteTxRx(port, i, 11, 0)
        ph.write1ByteTxRx(port, i, 64, 1)
    bus.publish(2_345_000, (0.3, -0.5), (1.0, -2.0))
    read = GroupSyncRead(port, ph, 120, 16)
    assert read.addParam(1) and read.addParam(2)
    assert read.txRxPacket() == COMM_SUCCESS
    assert read.getData(1, 120, 2) == 2345 % 32768
    pos1 = read.getData(1, 132, 4)
    assert pos1 == 2048 + round(0.3 / (2 * math.pi / 4096))
    pos2 = read.getData(2, 132, 4)
    assert pos2 == 2048 + round(-0.5 / (2 * math.pi / 4096))
    vel2 = read.getData(2, 128, 4)
    vel2 = vel2 - (1 << 32) if vel2 >= 1 << 31 else vel2
    assert vel2 == round(-2.0 * 60 / (2 * math.pi) / 0.229)
    write = GroupSyncWrite(port, ph, 102, 2)
    write.addParam(1, [100, 0])
    write.addParam(2, [(-200) & 0xFF, ((-200) & 0xFFFF) >> 8])
    assert write.txPacket() == COMM_SUCCESS
    tau = bus.torques_nm()
    kt = 4.1 / 2.3 * 2.69e-3
    assert tau == pytest.approx((100 * kt, -200 * kt))
    assert tau[0] > 0 > tau[1], "positive Goal Current drives the joint's positive direction"
    # Torque off: no torque whatever the goal.
    ph.write1ByteTxRx(port, 1, 64, 0)
    assert bus.torques_nm()[0] == 0.0


def test_position_mode_pulls_towards_the_goal_within_the_current_limit(rig):
    bus, port, ph = rig
    ph.write2ByteTxRx(port, 1, 38, 300)  # Current Limit
    ph.write1ByteTxRx(port, 1, 64, 1)  # Operating Mode stays 3 (position), the factory default
    bus.publish(0, (0.0, 0.0), (0.0, 0.0))
    ph.write4ByteTxRx(port, 1, 116, 2148)  # 100 counts ahead
    assert bus.torques_nm()[0] > 0
    bus.publish(2000, (0.5, 0.0), (0.0, 0.0))  # now well past it
    assert bus.torques_nm()[0] == pytest.approx(-300 * 4.1 / 2.3 * 2.69e-3)


def test_lockstep_holds_a_second_read_until_the_next_sample(rig):
    bus, port, ph = rig
    read = GroupSyncRead(port, ph, 120, 16)
    read.addParam(1)
    write = GroupSyncWrite(port, ph, 102, 2)
    write.addParam(1, [0, 0])
    bus.publish(1_000_000, (0.0, 0.0), (0.0, 0.0))
    assert not bus.waiting_for_command(), "no waiting before the master's first goal"
    assert read.txRxPacket() == COMM_SUCCESS
    write.txPacket()
    assert bus.engaged and not bus.waiting_for_command()
    bus.publish(1_002_000, (0.0, 0.0), (0.0, 0.0))
    assert bus.waiting_for_command(), "after a sample the plant waits for its goal"
    assert read.txRxPacket() == COMM_SUCCESS and read.getData(1, 120, 2) == 1002
    write.txPacket()
    assert not bus.waiting_for_command()
    # A read of the same sample is held (no reply now) ...
    assert read.txPacket() == COMM_SUCCESS
    assert port._rx == b"" and bus.stats.held_reads == 1
    # ... and answered with the next one.
    bus.publish(1_004_000, (0.0, 0.0), (0.0, 0.0))
    port._rx += bus.take_output()
    assert read.rxPacket() == COMM_SUCCESS and read.getData(1, 120, 2) == 1004
    bus.publish(1_006_000, (0.0, 0.0), (0.0, 0.0))
    bus.missed()
    assert bus.waiting_for_command(), "a late master is waited for again at the next step"
    for _ in range(dx.MAX_MISSES - 1):
        bus.missed()
    assert not bus.waiting_for_command(), "a master gone for MAX_MISSES steps is not waited for"


def test_a_cycle_longer_than_the_step_at_the_bus_baud_rate_is_an_overrun(rig):
    bus, port, ph = rig
    for i in (1, 2):
        ph.write1ByteTxRx(port, i, 11, 0)
        ph.write1ByteTxRx(port, i, 64, 1)
    read = GroupSyncRead(port, ph, 120, 16)
    read.addParam(1)
    read.addParam(2)
    write = GroupSyncWrite(port, ph, 102, 2)
    write.addParam(1, [50, 0])
    write.addParam(2, [50, 0])

    def cycle(t_us):
        bus.publish(t_us, (0.0, 0.0), (0.0, 0.0))
        read.txRxPacket()
        write.txPacket()

    cycle(0)
    cycle(2000)
    assert bus.stats.overruns == 0  # 1 Mbps, return delay 500 us x 2: fits in 2 ms
    tau_fast = bus.torques_nm()
    assert tau_fast[0] > 0
    for i in (1, 2):  # the factory 57600 baud: about 14 ms per cycle
        ph.write1ByteTxRx(port, i, 64, 0)
        ph.write1ByteTxRx(port, i, 8, 1)
        ph.write1ByteTxRx(port, i, 64, 1)
    write.changeParam(1, [200, 0])
    cycle(4000)
    assert bus.stats.overruns == 1
    assert bus.torques_nm() != pytest.approx((200 * 4.1 / 2.3 * 2.69e-3, 0.0)), "an overrun's goal is late"
    bus.publish(6000, (0.0, 0.0), (0.0, 0.0))
    assert bus.torques_nm()[0] == pytest.approx(200 * 4.1 / 2.3 * 2.69e-3), "... by one step"
