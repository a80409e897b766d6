"""What the control loop needs from the rig's devices, whatever drives them."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol, overload

import numpy as np


class ServoReading(NamedTuple):
    """One servo's registers 36-46 (and the goal last written) as read this step.

    A named tuple: a real bus makes four of these every 20 ms (the simulated one hands over
    :class:`RowReadings`, which makes them only when asked).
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


_new_tuple = tuple.__new__  # builds a ServoReading without the named tuple's keyword path


class RowReadings(Sequence[ServoReading]):
    """A step's readings held as an (n, 12) int64 array, ``rows`` (the fields of a
    :class:`ServoReading` in order; bools 0 or 1), for a bus that has them as an array: the
    :class:`ServoReading` tuples are made only when an item is looked at (the simulated rig's
    loop, recorder and frame read the array and never do).

    ``positions`` are the present positions as ints; ``fault_free`` says every servo
    answered with no error bits (the bus that made the rows vouches for it), so the loop
    need not look at each reading to know there is no fault to record.
    """

    __slots__ = ("rows", "positions", "fault_free", "_items")

    def __init__(self, rows: np.ndarray, fault_free: bool) -> None:
        self.rows = rows
        self.positions: list[int] = rows[:, 1].tolist()
        self.fault_free = fault_free
        self._items: list[ServoReading] | None = None

    def _readings(self) -> list[ServoReading]:
        items = self._items
        if items is None:
            items = self._items = [
                _new_tuple(ServoReading, (*r[:6], r[6] == 1, *r[7:11], r[11] == 1))
                for r in self.rows.tolist()
            ]
        return items

    @overload
    def __getitem__(self, i: int) -> ServoReading: ...
    @overload
    def __getitem__(self, i: slice) -> list[ServoReading]: ...
    def __getitem__(self, i: int | slice) -> ServoReading | list[ServoReading]:
        return self._readings()[i]

    def __iter__(self) -> Iterator[ServoReading]:
        return iter(self._readings())

    def __len__(self) -> int:
        return len(self.rows)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, RowReadings):
            other = other._readings()
        return self._readings() == other

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"RowReadings({self._readings()!r})"


class EmgBlock(NamedTuple):
    """``samples`` (channels, n) volts; ``first_index`` of samples[:, 0]; ``gap`` lost before;
    ``mav``, if the source computed it as it made the samples, their
    :func:`dynswitch.capture.emg.mav` (the loop computes it otherwise).

    A named tuple, like :class:`ServoReading`: one is made every 20 ms.
    """

    samples: np.ndarray
    first_index: int
    gap: int
    mav: np.ndarray | None = None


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
