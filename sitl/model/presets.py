"""Vehicle presets: the MJCF in this folder, edited through MjSpec.

`paper` is the seed paper's vehicle (quadrotor 2 kg, inertia diag(1.24, 1.24, 2.48) kg m^2, about
30x a real Pelican) with ideal rotors; `realistic` is a physically valid Pelican inertia with a
20 ms first-order rotor lag. README.md beside this file gives every number's source.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco

MODEL_DIR = Path(__file__).resolve().parent
SCENE_XML = MODEL_DIR / "scene.xml"

ROTOR_ACTUATORS = ("rotor0", "rotor1", "rotor2", "rotor3")
SERVO_ACTUATORS = ("servo1", "servo2")
ARM_JOINTS = ("joint1", "joint2")


@dataclass(frozen=True)
class VehiclePreset:
    name: str
    body_inertia_kg_m2: tuple[float, float, float]
    rotor_tau_s: float  # first-order rotor lag; 0 = ideal rotor (no actuator state)
    rotor_thrust_max_n: float = 10.35
    rotor_km_m: float = 0.016  # drag torque / thrust
    servo_torque_max_nm: float = 2.5


PRESETS: dict[str, VehiclePreset] = {
    "paper": VehiclePreset("paper", (1.24, 1.24, 2.48), rotor_tau_s=0.0),
    "realistic": VehiclePreset("realistic", (0.0347, 0.0458, 0.0805), rotor_tau_s=0.020),
}


def get_preset(name: str) -> VehiclePreset:
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown vehicle preset {name!r} (choose from {', '.join(PRESETS)})") from None


def build_spec(preset: VehiclePreset) -> mujoco.MjSpec:
    spec = mujoco.MjSpec.from_file(str(SCENE_XML))
    body = spec.body("pelican")
    body.inertia = list(preset.body_inertia_kg_m2)
    body.fullinertia = [float("nan")] * 6  # use the diagonal inertia above
    for name in ROTOR_ACTUATORS:
        act = spec.actuator(name)
        act.gainprm[0] = preset.rotor_thrust_max_n
        act.gear[5] = preset.rotor_km_m if act.gear[5] > 0 else -preset.rotor_km_m
        if preset.rotor_tau_s > 0.0:
            act.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
            act.dynprm[0] = preset.rotor_tau_s
            act.actlimited = True
            act.actrange = [0.0, 1.0]
        else:
            act.dyntype = mujoco.mjtDyn.mjDYN_NONE
    for name in SERVO_ACTUATORS:
        act = spec.actuator(name)
        act.ctrlrange = [-preset.servo_torque_max_nm, preset.servo_torque_max_nm]
    return spec


def build_model(preset: VehiclePreset | str) -> mujoco.MjModel:
    """Compile the scene for a preset (name or object)."""
    if isinstance(preset, str):
        preset = get_preset(preset)
    return build_spec(preset).compile()
