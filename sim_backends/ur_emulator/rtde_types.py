"""RTDE variable names and their wire types (UR's RTDE guide), and struct formats to pack them.

The client decodes data packages with its own name→type table, so every variable must go out with its
real type (docs/facts/ur-rtde-facts.md, "Wire protocol").
"""

from __future__ import annotations

import re
import struct

# RTDE type name -> struct format (big-endian on the wire; the '>' is added per recipe)
TYPE_FORMATS: dict[str, str] = {
    "BOOL": "?",
    "UINT8": "B",
    "UINT32": "I",
    "UINT64": "Q",
    "INT32": "i",
    "DOUBLE": "d",
    "VECTOR3D": "3d",
    "VECTOR6D": "6d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
}

_V6 = "VECTOR6D"
OUTPUT_TYPES: dict[str, str] = {
    "timestamp": "DOUBLE",
    **dict.fromkeys(
        [
            "target_q",
            "target_qd",
            "target_qdd",
            "target_current",
            "target_moment",
            "actual_q",
            "actual_qd",
            "actual_qdd",
            "actual_current",
            "actual_current_as_torque",
            "actual_moment",
            "joint_control_output",
            "actual_TCP_pose",
            "actual_TCP_speed",
            "actual_TCP_force",
            "target_TCP_pose",
            "target_TCP_speed",
            "joint_temperatures",
            "actual_joint_voltage",
            "ft_raw_wrench",
            "payload_inertia",
            "tcp_offset",
        ],
        _V6,
    ),
    **dict.fromkeys(
        ["actual_tool_accelerometer", "payload_cog", "elbow_position", "elbow_velocity"], "VECTOR3D"
    ),
    **dict.fromkeys(
        [
            "actual_execution_time",
            "speed_scaling",
            "target_speed_fraction",
            "actual_momentum",
            "actual_main_voltage",
            "actual_robot_voltage",
            "actual_robot_current",
            "standard_analog_input0",
            "standard_analog_input1",
            "standard_analog_output0",
            "standard_analog_output1",
            "payload",
        ],
        "DOUBLE",
    ),
    "actual_digital_input_bits": "UINT64",
    "actual_digital_output_bits": "UINT64",
    "robot_mode": "INT32",
    "safety_mode": "INT32",
    "safety_status": "INT32",
    "joint_mode": "VECTOR6INT32",
    "runtime_state": "UINT32",
    "robot_status_bits": "UINT32",
    "safety_status_bits": "UINT32",
    "output_bit_registers0_to_31": "UINT32",
    "output_bit_registers32_to_63": "UINT32",
}

INPUT_TYPES: dict[str, str] = {
    "external_force_torque": _V6,
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "standard_digital_output_mask": "UINT8",
    "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8",
    "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8",
    "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8",
    "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE",
    "standard_analog_output_1": "DOUBLE",
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
}

N_REGISTERS = 48
_REGISTER = re.compile(r"^(input|output)_(int|double)_register_(\d+)$")


def register_ref(name: str) -> tuple[str, str, int] | None:
    """('input'|'output', 'int'|'double', index) for a register variable name, else None."""
    m = _REGISTER.match(name)
    if not m or int(m.group(3)) >= N_REGISTERS:
        return None
    return m.group(1), m.group(2), int(m.group(3))


def _register_type(name: str) -> str | None:
    ref = register_ref(name)
    if ref is None:
        return None
    return "INT32" if ref[1] == "int" else "DOUBLE"


def output_type(name: str) -> str | None:
    """Type of a variable a client may subscribe to (outputs, and input registers read back)."""
    return OUTPUT_TYPES.get(name) or INPUT_TYPES.get(name) or _register_type(name)


def input_type(name: str) -> str | None:
    """Type of a variable a client may write; output registers are not writable."""
    ref = register_ref(name)
    if ref is not None:
        return _register_type(name) if ref[0] == "input" else None
    return INPUT_TYPES.get(name)


def recipe_struct(types: list[str]) -> struct.Struct:
    """Struct for a data package body: recipe id (uint8) followed by the values."""
    return struct.Struct(">B" + "".join(TYPE_FORMATS[t] for t in types))


def type_width(type_name: str) -> int:
    """How many scalar values one variable of this type carries."""
    fmt = TYPE_FORMATS[type_name]
    return int(fmt[:-1]) if len(fmt) > 1 else 1
