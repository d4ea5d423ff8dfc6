"""The companion's servo driver (companion/servo.py, from the X-series e-manual) and the plant's
emulated servo (sitl/dynamixel.py) agree on the control table and the units: the two sides share
no code, as a real servo and its driver do not."""

from __future__ import annotations

import math

from companion import servo as drv
from sitl import dynamixel as dx


def test_addresses_and_units_agree():
    it = dx.ITEMS
    assert it["Operating Mode"].address == drv.ADDR_OPERATING_MODE
    assert it["Return Delay Time"].address == drv.ADDR_RETURN_DELAY
    assert it["Current Limit"].address == drv.ADDR_CURRENT_LIMIT
    assert it["Torque Enable"].address == drv.ADDR_TORQUE_ENABLE
    assert it["Goal Current"].address == drv.ADDR_GOAL_CURRENT and it["Goal Current"].size == 2
    assert it["Realtime Tick"].address == drv.ADDR_STATE
    assert it["Present Position"].address + it["Present Position"].size == drv.ADDR_STATE + drv.STATE_LEN
    assert (dx.COUNTS_PER_REV, dx.CENTER_COUNT) == (drv.COUNTS_PER_REV, drv.CENTER_COUNT)
    assert (dx.RPM_PER_UNIT, dx.CURRENT_UNIT_A, dx.MODE_CURRENT) == (drv.RPM_PER_UNIT, drv.CURRENT_UNIT_A, drv.MODE_CURRENT)
    model = drv.MODELS[it["Model Number"].default]
    assert model.name == "XM430-W350" and math.isclose(model.kt_nm_per_a, dx.KT_NM_PER_A)
    assert model.current_limit_max == it["Current Limit"].max
