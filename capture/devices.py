"""What the control loop needs from the rig's devices, whatever drives them."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

import numpy as np


class ServoReading(NamedTuple):
    """One servo's registers 36-46 (and the goal last written) as read this step.

    A named tuple: the loop makes four of these every 20 ms.
    """

    servo_id: int
    present_position: int
    present_speed: int  # AX-12 encoding, bit 10 = clockwise
    present_load: int  # AX-12 encoding, bit 10 = clockwise
    present_voltage: int  # 0.1 V
    present_temperature: int  # deg C
    moving: bool
    goal_position: int
    moving_speed: int
    error_bits: int = 0
    retries: int = 0
    ok: bool = True


class ServoReadings(list):
    """A step's :class:`ServoReading` list with the same values as an (n, 12) int64 array,
    ``rows`` (fields in order; bools 0 or 1), for a bus that has them as an array anyway:
    the frame is then built without converting them back."""

    rows: np.ndarray


class EmgBlock(NamedTuple):
    """``samples`` (channels, n) volts; ``first_index`` of samples[:, 0]; ``gap`` lost before.

    A named tuple, like :class:`ServoReading`: one is made every 20 ms.
    """

    samples: np.ndarray
    first_index: int
    gap: int


@dataclass
class DisplayState:
    """What the user's display shows: the selected joint and the list in force from it."""

    selected: int = 1
    in_force: tuple[int, ...] = (1, 2, 3, 0)
    history: list[str] = field(default_factory=list)


class ServoBus(Protocol):
    ids: tuple[int, ...]
    limits: tuple[tuple[int, int], ...]

    def start(self) -> None: ...
    def read(self) -> list[ServoReading]: ...
    def command(self, goals: list[int], speeds: list[int]) -> None: ...
    def stop(self) -> None: ...
    def status(self) -> dict[str, int]: ...


class EmgSource(Protocol):
    channel_names: tuple[str, ...]
    sample_rate_hz: float

    def start(self) -> None: ...
    def read(self, n_samples: int) -> EmgBlock: ...
    def stop(self) -> None: ...


class ForceSensor(Protocol):
    def read(self) -> float: ...
