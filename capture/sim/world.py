"""The simulated MTT rig: four AX-12 servos, the task, the user and their EMG, one seed.

:class:`SimWorld` owns the physics; :class:`SimServoBus`, :class:`SimEmgSource` and
:class:`SimForceSensor` are its devices, with the same interfaces as the real ones, so the
control loop cannot tell them apart. Everything random draws from generators spawned from one
seed, in a fixed order, so one seed gives one trial.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ...schemas import ax12
from ...schemas.catalogue import JOINT_LIMITS, JOINTS
from ..control import ControlConfig
from ..devices.interfaces import DisplayState, EmgBlock, RowReadings
from ..emg import CHANNELS
from . import task
from .emg import EmgSynth, EmgSynthConfig
from .servo import (
    BLOCK_ABOVE,
    EXTRA_LOAD,
    LOAD,
    PAYLOAD,
    POSITION,
    VELOCITY,
    ServoBank,
    ServoParams,
    SimServo,
)
from .user import SimUser, UserConfig

SERVO_IDS = (1, 2, 3, 4)
_new_tuple = tuple.__new__


@dataclass(frozen=True)
class SimConfig:
    """The simulated rig, task and user."""

    n_balls: int = 5
    ambient_c: float = 24.0
    supply_v: float = 12.1
    supply_sag_v: float = 0.9  # voltage drop at full total load
    battery_drift_v_per_s: float = -0.0004
    user: UserConfig = field(default_factory=UserConfig)
    subject_seed: int = 0  # a population's subjects differ in this (their own randomness)
    emg: EmgSynthConfig = field(default_factory=EmgSynthConfig)


def servo_params() -> list[ServoParams]:
    """The four servos of the arm: limits from the catalogue, loads from the arm's links."""
    lim = JOINT_LIMITS
    return [
        ServoParams(1, *lim["shoulder"], lag_s=0.08, gravity_load=0.0, friction_load=40.0),
        ServoParams(
            2, *lim["elbow"], lag_s=0.06, gravity_load=230.0, gravity_zero=470, payload_load=60.0
        ),
        ServoParams(
            3, *lim["wrist"], lag_s=0.05, gravity_load=70.0, gravity_zero=520, payload_load=30.0
        ),
        ServoParams(4, *lim["hand"], lag_s=0.04, gravity_load=0.0, friction_load=25.0),
    ]


class SimWorld:
    """Physics of the simulated rig, advanced by the control loop once per step."""

    def __init__(self, config: SimConfig, control: ControlConfig, seed: int, trial: int) -> None:
        self.config = config
        ss = np.random.SeedSequence([int(seed), int(trial), int(config.subject_seed)])
        r_task, r_user, r_emg, r_servo, r_start = (np.random.default_rng(s) for s in ss.spawn(5))
        self.task = task.BoxAndBlocks(config.n_balls, r_task)
        # the arm at rest where the last trial left it: each servo settled on its goal (a
        # whole position unit) before step 0, so holding it moves nothing
        start = [
            round(task.SHOULDER_RIGHT + r_start.uniform(-10, 10)),
            round(task.ELBOW_RAISED + r_start.uniform(-10, 10)),
            round(task.WRIST_NEUTRAL + r_start.uniform(-10, 10)),
            round(task.HAND_OPEN + r_start.uniform(-5, 5)),
        ]
        temperatures = [config.ambient_c + r_start.uniform(8, 16) for _ in start]
        # the four servos' state in the arrays of one bank, stepped and read in one call each;
        # ``servos`` are views of its rows (what the bus emulator drives)
        self.bank = ServoBank(servo_params(), start, temperatures, r_servo)
        self.servos: list[SimServo] = self.bank.servos
        self.emg = EmgSynth(config.emg, len(CHANNELS), r_emg)
        self._motion_artefact = config.emg.motion_artefact_v_per_rad_s > 0.0
        full_mav = config.emg.full_activation_rms_v * np.sqrt(2.0 / np.pi)
        self._full_mav = full_mav
        self.user = SimUser(config.user, control, full_mav, self.task, r_user, trial=trial)
        self.display = DisplayState()
        self.t_s = 0.0
        self.force_v = 0.0
        self.supply_v = config.supply_v
        self.sample_index = 0
        self._slip_chance = config.user.slip_chance * max(0.0, config.user.variability)
        # the user's fatigue to 2 decimals, as last rounded: within 0.004 of it, a fatigue
        # rounds to it again (its neighbours lie 0.01 away), so round() runs about once in
        # 30 s of a trial, not every step
        self._fatigue_rounded = math.nan
        # a bus that reads every servo after every step (SimServoBus) has the world read
        # them as it steps them, in one call: the rows read, until the bus takes them
        self.read_with_step = False
        self.rows_read: np.ndarray | None = None

    def positions(self) -> np.ndarray:
        return self.bank.f[:, POSITION].copy()

    def emg_block(self, n_samples: int) -> np.ndarray:
        """The user acts on what they see now; their EMG for the coming step, (3, n) volts."""
        # the true positions as floats (what positions() holds, without the array)
        pos = self.bank.f[:, POSITION].tolist()
        act = self.user.act(self.t_s, pos, self.display.selected, self.display.in_force)
        # the user's fatigue reaches the muscles: the spectrum falls (from the next noise
        # segment) and the amplitude per unit of drive rises, which the user, watching the
        # arm, makes up for with less drive (so the controller sees the MAV it always did)
        f = self.user.fatigue
        fatigue = self._fatigue_rounded
        if not abs(f - fatigue) < 0.004:  # (then round(f, 2) is the value it was)
            fatigue = self._fatigue_rounded = round(f, 2)
        if fatigue != self.emg.fatigue:
            self.emg.fatigue = fatigue
            self.user.full_mav = self._full_mav * (
                1.0 + self.config.emg.fatigue_amplitude_rise * self.emg.fatigue
            )
        speed = 0.0
        if self._motion_artefact:
            v0, v1, v2, v3 = self.bank.f[:, VELOCITY].tolist()  # sum() of the four, in order
            speed = (abs(v0) + abs(v1) + abs(v2) + abs(v3)) * ax12.RAD_PER_UNIT
        return self.emg.block(act, n_samples, speed)

    def advance(self, dt_s: float) -> None:
        """Move the world on by one step after the servos have been commanded."""
        cfg = self.config
        f = self.bank.f
        # the true positions and loads as floats (columns of the bank)
        shoulder, elbow, wrist, hand = f[:, POSITION].tolist()
        l0, l1, l2, l3 = f[:, LOAD].tolist()
        obstacle, self.force_v = self.task.update(shoulder, elbow, wrist, hand, self._slip_chance)
        # the hand's grip load and obstacle, the payload of elbow and wrist (item writes: a
        # slice written from a tuple costs several times as much)
        extra = 0.0
        if obstacle is not None and hand >= task.HAND_CONTACT:
            extra = 9.0 * (hand - task.HAND_CONTACT)
        f[3, EXTRA_LOAD] = extra
        f[3, BLOCK_ABOVE] = np.nan if obstacle is None else obstacle
        r = self.bank.r
        r[1, PAYLOAD] = r[2, PAYLOAD] = 1 if self.task.state.held is not None else 0
        # sum() of the four, in order, written out (no generator every 20 ms)
        total = (abs(l0) + abs(l1) + abs(l2) + abs(l3)) / 1023.0
        supply_v = self.supply_v = (
            cfg.supply_v + cfg.battery_drift_v_per_s * self.t_s - cfg.supply_sag_v * total / 4.0
        )
        if self.read_with_step:
            self.rows_read = self.bank.step_and_read(dt_s, cfg.ambient_c, supply_v)
        else:
            self.bank.step(dt_s, cfg.ambient_c, supply_v)
        self.t_s += dt_s

    @property
    def finished(self) -> bool:
        return self.user.finished


class SimServoBus:
    """The servo bus of the simulated rig, reading and writing the simulated registers."""

    def __init__(self, world: SimWorld) -> None:
        self.world = world
        self.ids = SERVO_IDS
        self.limits = tuple(JOINT_LIMITS[j] for j in JOINTS)
        world.read_with_step = True  # each step's read is made as the world steps

    def start(self) -> None:
        for s in self.world.servos:
            s.torque_enabled = True

    def read(self) -> RowReadings:
        """The four servos' readings as the bank's array (a bank's rows never carry an
        error, a retry or a lost reply); the tuples are made only if looked at. After a
        step these are the rows the world read as it stepped the servos."""
        world = self.world
        rows = world.rows_read
        if rows is None:
            rows = world.bank.read()
        else:
            world.rows_read = None
        return RowReadings(rows, fault_free=True)

    def command(self, goals: list[int], speeds: list[int]) -> None:
        self.world.bank.command(goals, speeds)

    def stop(self) -> None:
        for s in self.world.servos:
            s.torque_enabled = False

    def status(self) -> dict[str, int]:
        return {"errors": 0, "retries": 0, "timeouts": 0, "checksum_errors": 0}


class SimEmgSource:
    """Three channels of simulated EMG at 2 kHz, contiguous by construction."""

    channel_names = CHANNELS

    def __init__(
        self, world: SimWorld, sample_rate_hz: float = 2000.0, prefill_s: float = 0.0
    ) -> None:
        self.world = world
        self.sample_rate_hz = sample_rate_hz
        self.next_index = 0
        self.prefill_s = prefill_s  # synthesise this much EMG before the trial starts

    def start(self) -> None:
        self.next_index = 0
        if self.prefill_s > 0:
            self.world.emg.noise.prefill(self.prefill_s)

    def read(self, n_samples: int) -> EmgBlock:
        block = self.world.emg_block(n_samples)
        first = self.next_index
        self.next_index = first + n_samples
        # the named tuple made without its keyword path (one every 20 ms); the synth made
        # the block's MAV with it
        return _new_tuple(EmgBlock, (block, first, 0, self.world.emg.mav))

    def stop(self) -> None:
        pass


class SimForceSensor:
    """The gripper's force-sensitive resistor, in volts."""

    def __init__(self, world: SimWorld) -> None:
        self.world = world

    def read(self) -> float:
        return float(self.world.force_v)
