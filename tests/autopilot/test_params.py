"""Behaviour of the parameter table and store.

Pinned (autopilot/params.py docstring): PX4-style names (upper case, module prefix, <= 16
characters, the MAVLink param_id limit), unique; defaults in range; every declaration has a unit
and a description; set() rejects out-of-range, non-finite, unknown and non-integer-for-int32
values with ParamError; the `paper` preset is the seed paper's printed gains (section IV) and the
declared defaults; loop rates as in ARCHITECTURE.md; the `tuned` preset is valid.
"""

from __future__ import annotations

import math
import re

import pytest

from autopilot.params import DEFS_BY_NAME, PARAM_DEFS, PRESETS, TUNED, ParamDef, ParamError, ParamStore

PAPER_GAINS = {
    "ATT_RP_P": 5.0, "ATT_RP_D": 5.0,
    "ATT_Y_P": -3.0, "ATT_Y_I": 0.001, "ATT_Y_D": 0.01,
    "POS_X_P": 10.0, "POS_Y_P": -10.0, "POS_XY_I": 0.1, "POS_XY_D": 7.0, "POS_XY_DD": 1.0,
    "POS_Z_P": 10.0, "POS_Z_I": 0.1, "POS_Z_D": 5.0, "POS_Z_DD": 1.0,
    "JNT_KP": 1.0, "JNT_KP1": 50.0, "JNT_KD": 0.1,
    "CLIK_K_POS": 1.0, "CLIK_K_ATT": 1.0,
}
ARCHITECTURE_RATES = {"SCH_JNT_HZ": 500, "SCH_ATT_HZ": 250, "SCH_EST_HZ": 250, "SCH_POS_HZ": 50,
                      "SCH_CLIK_HZ": 50}


# -- the table --------------------------------------------------------------------------------

def test_names_are_px4_style_and_unique():
    """Every name: <= 16 characters (MAVLink param_id), upper case with a module prefix, unique."""
    names = [d.name for d in PARAM_DEFS]
    assert len(names) == len(set(names))
    for n in names:
        assert 0 < len(n) <= 16, n
        assert n == n.upper(), n
        assert re.fullmatch(r"[A-Z][A-Z0-9]*_[A-Z0-9_]+", n), n
    assert set(DEFS_BY_NAME) == set(names)


def test_defaults_within_range_and_typed():
    """Each default lies in [min, max]; int32 parameters have integer defaults and bounds."""
    for d in PARAM_DEFS:
        assert d.type in ("float", "int32"), d.name
        assert d.min <= d.default <= d.max, d.name
        assert all(math.isfinite(v) for v in (d.min, d.default, d.max)), d.name
        if d.type == "int32":
            assert float(d.default).is_integer() and float(d.min).is_integer() and float(d.max).is_integer(), d.name


def test_every_param_has_unit_and_description():
    """Every ParamDef carries a unit string (empty only for flags/ratios) and a description."""
    for d in PARAM_DEFS:
        assert isinstance(d.unit, str), d.name
        assert isinstance(d.description, str) and d.description.strip(), d.name
        assert d.group, d.name
        if d.unit == "" and d.type == "int32" and d.name not in ("MAV_SYS_ID", "SYS_AUTOSTART"):
            # a unitless integer is a flag or an enumeration with a small range (EST_AID 0/1,
            # NAV_DLL_ACT 0..6); ids are the exception
            assert d.min == 0 and d.max <= 10, d.name


def test_rates_and_gains_have_their_units():
    """Units are declared where a physical quantity is meant (spot checks)."""
    assert DEFS_BY_NAME["SCH_ATT_HZ"].unit == "Hz"
    assert DEFS_BY_NAME["VEH_MASS_KG"].unit == "kg"
    assert DEFS_BY_NAME["MPC_TILTMAX_AIR"].unit == "deg"
    assert DEFS_BY_NAME["AM_TAU_MAX_NM"].unit == "N m"


@pytest.mark.parametrize("kwargs", [dict(name="lower_case"), dict(name="A_VERY_LONG_NAME_17"), dict(name=""),
                                    dict(default=20.0)])
def test_bad_declarations_are_refused(kwargs):
    """ParamDef refuses lower-case or over-long names and defaults outside the range."""
    base = dict(name="TST_X", type="float", default=1.0, unit="", min=0.0, max=10.0, description="test")
    base.update(kwargs)
    with pytest.raises(ValueError):
        ParamDef(**base)


# -- the store --------------------------------------------------------------------------------

def test_store_starts_at_defaults_in_declaration_order():
    """A fresh `paper` store holds every declared default, in declaration order (MAVLink index)."""
    s = ParamStore()
    assert [k for k, _ in s.items()] == [d.name for d in PARAM_DEFS]
    assert s.as_dict() == {d.name: d.default for d in PARAM_DEFS}
    assert len(s) == len(PARAM_DEFS)


@pytest.mark.parametrize("name,value", [
    ("ATT_RP_P", 101.0),        # above max
    ("ATT_RP_P", -0.1),         # below min
    ("ATT_RP_P", math.nan),
    ("ATT_RP_P", math.inf),
    ("NO_SUCH_PARAM", 1.0),
    ("SCH_ATT_HZ", 250.5),      # int32, not an integer
    ("EST_AID", 2),             # int32 out of range
    ("POS_X_P", -10.0),         # the other sign diverges: excluded by the range
    ("POS_Y_P", 10.0),
    ("ATT_Y_P", 3.0),
])
def test_set_rejects_invalid_values(name, value):
    """set() raises ParamError (a ValueError) for out-of-range, non-finite, unknown, non-integer int32."""
    s = ParamStore()
    before = s.as_dict()
    with pytest.raises(ParamError):
        s.set(name, value)
    assert issubclass(ParamError, ValueError)
    # And the store is unchanged
    assert s.as_dict() == before


def test_set_accepts_valid_values_and_casts_int32():
    """set() stores valid values; an integral float for an int32 parameter is stored as int."""
    s = ParamStore()
    assert s.set("ATT_RP_P", 7.5) == 7.5 and s["ATT_RP_P"] == 7.5
    assert s.set("SCH_ATT_HZ", 500.0) == 500
    assert isinstance(s["SCH_ATT_HZ"], int)
    # Range ends are inclusive
    d = DEFS_BY_NAME["MPC_TILTMAX_AIR"]
    assert s.set("MPC_TILTMAX_AIR", d.max) == d.max
    assert s.set("MPC_TILTMAX_AIR", d.min) == d.min


def test_get_unknown_raises_param_error():
    """get() of an unknown name raises ParamError, not a bare KeyError."""
    with pytest.raises(ParamError):
        ParamStore().get("NOPE")


def test_overrides_are_validated():
    """Constructor overrides go through set(): an invalid one raises ParamError."""
    assert ParamStore(overrides={"EST_AID": 1})["EST_AID"] == 1
    with pytest.raises(ParamError):
        ParamStore(overrides={"EST_AID": 5})


# -- presets ----------------------------------------------------------------------------------

def test_paper_preset_is_the_printed_gains():
    """The `paper` preset equals the seed paper's printed gains (section IV), signs included."""
    s = ParamStore("paper")
    for name, value in PAPER_GAINS.items():
        assert s[name] == pytest.approx(value), name
    # and those are the declared defaults (`paper` changes nothing)
    assert PRESETS["paper"] == {}
    for name, value in PAPER_GAINS.items():
        assert DEFS_BY_NAME[name].default == pytest.approx(value), name


def test_paper_preset_keeps_the_paper_options_off():
    """The paper has no feed-forwards, integration window or path shaping: all off in `paper`."""
    s = ParamStore("paper")
    assert s["POS_VEL_FF"] == 0.0
    assert s["POS_I_WIN_M"] == 0.0
    assert s["JNT_GFF"] == 0 and s["ATT_ARM_FF"] == 0
    assert s["CLIK_SPEED_MAX"] == 0.0


def test_loop_rates_as_in_architecture():
    """SCH_* defaults: joints 500, attitude 250, estimator 250, position 50, CLIK 50 Hz."""
    for preset in ("paper", "tuned"):
        s = ParamStore(preset)
        for name, hz in ARCHITECTURE_RATES.items():
            assert s[name] == hz, (preset, name)


def test_tuned_preset_is_valid_and_differs_from_paper():
    """`tuned` applies only declared, in-range values, keeps the stabilising signs, and differs from `paper`."""
    s = ParamStore("tuned")
    for name, value in TUNED.items():
        assert name in DEFS_BY_NAME
        assert s[name] == pytest.approx(value)
    assert s["ATT_Y_P"] < 0  # tau_z = -U_yaw keeps Kp < 0 stabilising
    assert s["POS_X_P"] > 0 > s["POS_Y_P"]  # the paper's axis signs
    assert any(ParamStore("paper")[k] != v for k, v in TUNED.items())


def test_unknown_preset_raises():
    """An unknown preset name raises ParamError naming the choices."""
    with pytest.raises(ParamError, match="paper"):
        ParamStore("fastest")
