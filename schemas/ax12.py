"""Dynamixel AX-12 facts shared by the servo physics, the bus driver and the bus emulator.

Control-table addresses and units are those of the AX-12/AX-12+ e-manual (Protocol 1.0).
"""

from __future__ import annotations

import math

# Control table (EEPROM then RAM); (address, size in bytes).
MODEL_NUMBER = (0, 2)
FIRMWARE_VERSION = (2, 1)
ID = (3, 1)
BAUD_RATE = (4, 1)
RETURN_DELAY_TIME = (5, 1)
CW_ANGLE_LIMIT = (6, 2)
CCW_ANGLE_LIMIT = (8, 2)
TEMPERATURE_LIMIT = (11, 1)
MIN_VOLTAGE_LIMIT = (12, 1)
MAX_VOLTAGE_LIMIT = (13, 1)
MAX_TORQUE = (14, 2)
STATUS_RETURN_LEVEL = (16, 1)
ALARM_LED = (17, 1)
ALARM_SHUTDOWN = (18, 1)
TORQUE_ENABLE = (24, 1)
LED = (25, 1)
GOAL_POSITION = (30, 2)
MOVING_SPEED = (32, 2)
TORQUE_LIMIT = (34, 2)
PRESENT_POSITION = (36, 2)
PRESENT_SPEED = (38, 2)
PRESENT_LOAD = (40, 2)
PRESENT_VOLTAGE = (42, 1)
PRESENT_TEMPERATURE = (43, 1)
REGISTERED = (44, 1)
MOVING = (46, 1)
LOCK = (47, 1)
PUNCH = (48, 2)

CONTROL_TABLE_SIZE = 50
AX12_MODEL_NUMBER = 12

# The block read every step: present position .. moving (addresses 36-46, 11 bytes).
STATE_BLOCK_START = PRESENT_POSITION[0]
STATE_BLOCK_LENGTH = MOVING[0] + 1 - PRESENT_POSITION[0]

# Status packet error bits.
ERR_INPUT_VOLTAGE = 0x01
ERR_ANGLE_LIMIT = 0x02
ERR_OVERHEATING = 0x04
ERR_RANGE = 0x08
ERR_CHECKSUM = 0x10
ERR_OVERLOAD = 0x20
ERR_INSTRUCTION = 0x40

ERROR_NAMES = {
    ERR_INPUT_VOLTAGE: "input voltage",
    ERR_ANGLE_LIMIT: "angle limit",
    ERR_OVERHEATING: "overheating",
    ERR_RANGE: "range",
    ERR_CHECKSUM: "checksum",
    ERR_OVERLOAD: "overload",
    ERR_INSTRUCTION: "instruction",
}

DEG_PER_UNIT = 300.0 / 1023.0
RAD_PER_UNIT = math.radians(DEG_PER_UNIT)
CENTRE = 512
RPM_PER_SPEED_UNIT = 0.111
RAD_S_PER_SPEED_UNIT = RPM_PER_SPEED_UNIT * 2.0 * math.pi / 60.0
MAX_SPEED_UNITS = 1023
DIRECTION_BIT = 1024  # bit 10 of present speed / present load: set = clockwise


def error_text(bits: int) -> str:
    """Status error byte -> ``"overload, overheating"`` (empty when no bit is set)."""
    return ", ".join(name for bit, name in ERROR_NAMES.items() if bits & bit)


def encode_signed(value: int) -> int:
    """Signed magnitude (+ = counter-clockwise) -> AX-12 10-bit value with direction bit."""
    mag = min(abs(int(value)), 1023)
    return mag | DIRECTION_BIT if value < 0 else mag


def decode_signed(raw: int) -> int:
    """AX-12 speed/load register (0-2047) -> signed magnitude (+ = counter-clockwise)."""
    mag = raw & 0x3FF
    return -mag if raw & DIRECTION_BIT else mag


def position_to_rad(units: float) -> float:
    """Position register -> radians, 0 at the centre (512)."""
    return (units - CENTRE) * RAD_PER_UNIT


def speed_to_rad_s(signed_units: float) -> float:
    """Signed speed in register units -> rad/s."""
    return signed_units * RAD_S_PER_SPEED_UNIT


def rad_s_to_speed(rad_s: float) -> float:
    """rad/s -> signed speed in register units (not rounded)."""
    return rad_s / RAD_S_PER_SPEED_UNIT
