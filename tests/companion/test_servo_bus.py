"""The companion's servo master (`companion.servo`, ROBOTIS' dynamixel-sdk) against the plant's
emulated servos on a real pseudo-terminal, and every byte of that bus checked with the SDK."""

from __future__ import annotations

import math
import select
import time

import pytest
from dynamixel_sdk import (COMM_SUCCESS, INST_PING, INST_READ, INST_SYNC_READ, INST_SYNC_WRITE, INST_WRITE,
                           Protocol2PacketHandler)

from companion.servo import DynamixelArm, ServoError, counts_to_rad, torque_to_current_units, MODELS
from sitl.dynamixel import ServoBus
from sitl.servo_port import ServoBusPort

KT_UNIT = 4.1 / 2.3 * 2.69e-3  # N m per Goal Current unit of an XM430-W350


class Replay:
    """A PortHandler-like source of recorded bytes, for the SDK's own status-packet receiver."""

    def __init__(self, data: bytes):
        self.data = bytearray(data)
        self.is_using = False

    def readPort(self, n):  # noqa: N802 - the SDK's interface
        out = bytes(self.data[:n])
        del self.data[:n]
        return out

    def isPacketTimeout(self):  # noqa: N802
        return True


def split_packets(stream: bytes) -> list[bytes]:
    """Protocol 2.0 packets of a byte stream (header FF FF FD 00, little-endian length)."""
    out, pos = [], 0
    while pos < len(stream):
        assert stream[pos:pos + 4] == b"\xff\xff\xfd\x00", f"garbage on the bus at byte {pos}"
        n = stream[pos + 5] | (stream[pos + 6] << 8)
        out.append(stream[pos:pos + 7 + n])
        pos += 7 + n
    return out


@pytest.fixture
def bus_rig():
    capture: list = []
    port = ServoBusPort(ServoBus(step_us=2000), capture=capture)
    port.start()
    arm = DynamixelArm(port.device, 1_000_000, (1, 2), tau_max_nm=2.5, min_timeout_ms=500)
    yield port, arm, capture
    arm.close()
    port.close()


def cycle(port, arm, t_us, q, qd, tau):
    port.publish(t_us, q, qd)
    arm.request_state()
    r, _, _ = select.select([arm.fileno()], [], [], 2.0)
    assert r, "no answer from the servos"
    st = arm.read_state()
    assert st is not None
    writes = port.bus.stats.goal_writes
    arm.write_torques(tau)
    assert port.wait_command(2.0), "the plant did not get this step's goal"
    deadline = time.monotonic() + 2.0  # the first goal: the bus only waits once it has seen one
    while port.bus.stats.goal_writes == writes and time.monotonic() < deadline:
        time.sleep(0.001)
    return st


def test_the_master_sets_current_mode_reads_joints_and_commands_torques(bus_rig):
    port, arm, _ = bus_rig
    arm.open()
    servos = port.bus.servos
    for i in (1, 2):
        assert servos[i].get("Operating Mode") == 0 and servos[i].get("Torque Enable") == 1
        assert servos[i].get("Return Delay Time") == 0
        assert servos[i].get("Current Limit") == math.ceil(2.5 / KT_UNIT)
    t = 1_000_000
    for k in range(20):
        q = (0.2 + 0.01 * k, -0.4)
        st = cycle(port, arm, t + 2000 * k, q, (0.5, -1.0), (0.3, -0.2))
        assert st.tick_ms == ((t + 2000 * k) // 1000) % 32768
        assert st.q_rad[0] == pytest.approx(q[0], abs=math.pi / 4096) and st.q_rad[1] == pytest.approx(-0.4, abs=0.002)
        assert st.qdot_rad_s[0] == pytest.approx(0.5, abs=0.03) and st.qdot_rad_s[1] == pytest.approx(-1.0, abs=0.03)
        assert port.torques_nm() == pytest.approx((0.3, -0.2), abs=KT_UNIT)
    assert port.bus.stats.goal_writes == 20 and port.bus.stats.overruns == 0
    # The limit holds: a torque beyond it is clamped to the Current Limit.
    cycle(port, arm, t + 50_000, (0.0, 0.0), (0.0, 0.0), (9.0, -9.0))
    assert port.torques_nm()[0] == pytest.approx(math.ceil(2.5 / KT_UNIT) * KT_UNIT)
    assert port.torques_nm()[1] == pytest.approx(-math.ceil(2.5 / KT_UNIT) * KT_UNIT)


def test_all_bus_traffic_is_valid_protocol_2_for_the_sdk(bus_rig):
    port, arm, capture = bus_rig
    arm.open()
    for k in range(10):
        cycle(port, arm, 2000 * k, (0.1, 0.1), (0.0, 0.0), (0.1, 0.05))
    sdk = Protocol2PacketHandler()
    instructions = split_packets(b"".join(d for way, d in capture if way == "in"))
    status = b"".join(d for way, d in capture if way == "out")
    seen = set()
    for pkt in instructions:
        body = list(pkt)
        assert sdk.updateCRC(0, body, len(body) - 2) == pkt[-2] | (pkt[-1] << 8), "instruction CRC (SDK)"
        assert pkt[7] in (INST_PING, INST_READ, INST_WRITE, INST_SYNC_READ, INST_SYNC_WRITE)
        seen.add(pkt[7])
    assert {INST_PING, INST_WRITE, INST_SYNC_READ, INST_SYNC_WRITE} <= seen
    replay = Replay(status)
    n = 0
    while replay.data:
        pkt, result = sdk.rxPacket(replay, False)  # the SDK's own receiver: header, length, CRC, stuffing
        assert result == COMM_SUCCESS, f"status packet {n} rejected by the SDK: {sdk.getTxRxResult(result)}"
        assert pkt[7] == 0x55 and pkt[4] in (1, 2)
        n += 1
    # Every sync read is answered by both servos; pings and writes by the one addressed.
    assert n == len(instructions) - sum(1 for p in instructions if p[7] == INST_SYNC_WRITE) + \
        sum(1 for p in instructions if p[7] == INST_SYNC_READ)


def test_unit_conversions_and_clear_errors():
    m = MODELS[1020]
    assert counts_to_rad(2048) == 0.0 and counts_to_rad(3072) == pytest.approx(math.pi / 2)
    assert torque_to_current_units(1.0, m, 1193) == round(1.0 / KT_UNIT)
    assert torque_to_current_units(float("nan"), m, 1193) == 0
    assert torque_to_current_units(-100.0, m, 521) == -521
    with pytest.raises(ServoError, match="cannot open the servo bus"):
        DynamixelArm("/nonexistent/ttyUSB9").open()
    capture: list = []
    port = ServoBusPort(ServoBus(ids=(1, 2)), capture=capture)
    port.start()
    try:
        with pytest.raises(ServoError, match="servo 3 does not answer"):
            DynamixelArm(port.device, ids=(1, 3), min_timeout_ms=50).open()
    finally:
        port.close()
