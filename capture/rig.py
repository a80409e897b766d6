"""Building a rig's devices for a recording and running trials on them.

Three ways to get devices, one control loop:

- the simulated rig in-process (``servo_port=None``, EMG ``sim``): see
  :func:`dynswitch.capture.session.record_sim_trial`, which this module uses for that case;
- the simulated rig with its servo traffic over a real Protocol 1.0 bus: ``servo_port =
  "emulated"`` puts an :class:`~dynswitch.capture.devices.ax12_emulator.Ax12Emulator`, backed by the
  simulated servos, on a pty and drives it with the real bus driver;
- the MTT rig: AX-12 servos on a serial port and an EMG source (NI-DAQmx or Lab Streaming
  Layer), paced at 50 Hz on the wall clock.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..outputs import check_outputs, output_dir
from ..schemas.catalogue import JOINT_LIMITS, JOINTS
from ..schemas.errors import ConfigError, RecordingError
from .config import RecordConfig
from .devices.ax12_bus import Ax12Bus, BusConfig
from .devices.ax12_emulator import Ax12Emulator, FaultPlan
from .devices.interfaces import DisplayState, EmgSource, ForceSensor, ServoBus
from .loop import LoopResult, OnlineLearner, RigLoop
from .session import SIM_DESCRIPTION, STOP, metadata, open_recorder, record_sim_trial, trial_path
from .sim.world import SERVO_IDS, SimEmgSource, SimForceSensor, SimServoBus, SimWorld

log = logging.getLogger(__name__)

EMULATED = "emulated"


@dataclass(frozen=True)
class RigConfig:
    """Where the devices are. Stored in the recording's metadata when it is not the default.

    ``servo_port``: None (the simulated rig's in-process bus), ``"emulated"`` (the simulated
    servos behind a Protocol 1.0 emulator on a pty) or a serial device such as
    ``/dev/ttyUSB0``. ``emg``: ``"sim"``, ``"nidaq:Dev1/ai0:2"`` or ``"lsl:NAME"``.
    ``force``: ``"sim"``, ``"nidaq:Dev1/ai3"`` (a channel of the same DAQ task) or
    ``"none"``. ``servo_faults``: faults the emulator injects (see
    :meth:`~dynswitch.capture.devices.ax12_emulator.FaultPlan.parse`).
    """

    servo_port: str | None = None
    emg: str = "sim"
    force: str = "sim"
    servo_faults: str = ""
    baud_rate: int = 1_000_000
    servo_ids: tuple[int, ...] = SERVO_IDS
    rt_priority: int = 0  # SCHED_FIFO priority of the loop (and emulator) threads; 0: none

    def is_default(self) -> bool:
        return self == RigConfig()

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)


def check_rig(config: RecordConfig, rig: RigConfig) -> None:
    """Refuse combinations that cannot run, with a one-line reason."""
    if config.rig == "sim":
        if rig.emg != "sim" or rig.force not in ("sim", "none"):
            raise ConfigError("the simulated rig uses the simulated EMG and force sensor")
        if rig.servo_port not in (None, EMULATED):
            raise ConfigError(
                f"the simulated rig's servo port is 'emulated' or none, not {rig.servo_port!r}"
            )
    elif config.rig == "mtt":
        if rig.servo_port in (None, EMULATED):
            raise ConfigError("the MTT rig needs --servo-port DEVICE (e.g. /dev/ttyUSB0)")
        if rig.emg == "sim":
            raise ConfigError("the MTT rig needs --emg nidaq:DEV/aiA:B or lsl:NAME")
        if rig.force == "sim":
            raise ConfigError("the MTT rig's force sensor is --force-sensor nidaq:DEV/aiN or none")
        if not config.realtime:
            raise ConfigError("the MTT rig runs in real time (--realtime)")
    else:
        raise ConfigError(f"unknown rig {config.rig!r}")
    if rig.servo_faults and rig.servo_port != EMULATED:
        raise ConfigError("servo faults are injected into the emulated bus only")
    if rig.servo_faults:
        FaultPlan.parse(rig.servo_faults)


class _EmulatedWorld:
    """The simulated world seen through the emulated bus: before it advances, every command
    written to the bus has been handled, so commands act in the step they were sent."""

    def __init__(
        self, world: SimWorld, emulator: Ax12Emulator, bus: Ax12Bus, wait_s: float
    ) -> None:
        self.world = world
        self.emulator = emulator
        self.bus = bus
        self.wait_s = wait_s
        self.display: DisplayState = world.display
        self.task = world.task

    def advance(self, dt_s: float) -> None:
        # lateness is judged per step: this step's starts now
        self.emulator.take_interval()
        self.bus.take_late_ids()
        if not self.emulator.wait_consumed(self.bus.bytes_sent, self.wait_s):
            # the host delayed the bytes on the pty: the servos see the command a step late,
            # as they would a late packet, and the loop keeps its rate
            log.info("emulated bus: command not yet delivered when the world advanced")
        with self.emulator.lock:
            self.world.advance(dt_s)
        self.emulator.tick(self.world.t_s)

    def late_servos(self, lost: set[int]) -> set[int]:
        """Of the servos ``lost`` (no valid reply this step), those lost to the host's
        lateness rather than to a fault of the bus (see
        :meth:`~dynswitch.capture.devices.ax12_emulator.BusInterval.lost_to_lateness`). Waits
        (``wait_s`` at most) for the emulator to answer what the driver sent."""
        caught_up = self.emulator.wait_consumed(self.bus.bytes_sent, self.wait_s)
        interval = self.emulator.take_interval(behind=not caught_up)
        # and a reply the driver found late when it flushed the port for the next servo
        interval.late |= self.bus.take_late_ids()
        late = interval.lost_to_lateness(lost)
        if lost - late:
            log.debug("emulated bus: %s lost, not to lateness: %s", lost - late, interval)
        return late

    @property
    def finished(self) -> bool:
        return self.world.finished


class _NoForce:
    def read(self) -> float:
        return 0.0


@dataclass
class _Devices:
    bus: ServoBus
    emg: EmgSource
    force: ForceSensor
    world: Any = None
    emulator: Ax12Emulator | None = None
    description: str = SIM_DESCRIPTION

    def close(self) -> None:
        if self.emulator is not None:
            self.emulator.close()


def bus_limits() -> tuple[tuple[int, int], ...]:
    """The angle limits of the arm's four joints, in bus order."""
    return tuple(JOINT_LIMITS[j] for j in JOINTS)


def _build(config: RecordConfig, rig: RigConfig) -> _Devices:
    if config.rig == "sim":
        world = SimWorld(config.sim, config.control, config.seed, config.trial)
        # at real time the EMG of the whole trial is synthesised before it starts
        ahead = (config.duration_s or config.max_duration_s) + 1.0 if config.realtime else 0.0
        emg = SimEmgSource(world, config.sim.emg.sample_rate_hz, prefill_s=ahead)
        force: ForceSensor = SimForceSensor(world) if rig.force == "sim" else _NoForce()
        if rig.servo_port is None:
            return _Devices(SimServoBus(world), emg, force, world)
        plan = FaultPlan.parse(rig.servo_faults) if rig.servo_faults else None
        emulator = Ax12Emulator(
            world.servos, rig.servo_ids, faults=plan, rt_priority=rig.rt_priority
        )
        bus = Ax12Bus(
            BusConfig(
                emulator.port_name,
                rig.baud_rate,
                rig.servo_ids,
                bus_limits(),
                latency_timer_ms=0,
                # the emulator shares the host's cores with everything else; unpaced there is
                # no step deadline, so a busy host must not show up as servo timeouts
                margin_ms=3.0 if config.realtime else 15.0,
                io_budget_s=0.012 if config.realtime else 0.2,
            )
        )
        desc = json.loads(SIM_DESCRIPTION)
        desc["servos"] = "simulated Dynamixel AX-12+ (ids 1-4) behind a Protocol 1.0 emulator"
        return _Devices(
            bus,
            emg,
            force,
            # at real time a late command must not hold up the step; unpaced, wait for it
            _EmulatedWorld(world, emulator, bus, 0.003 if config.realtime else 0.5),
            emulator,
            json.dumps(desc, sort_keys=True),
        )
    from .devices.emg_sources import open_emg

    source, force_sensor = open_emg(rig.emg, rig.force)
    bus = Ax12Bus(BusConfig(str(rig.servo_port), rig.baud_rate, rig.servo_ids, bus_limits()))
    desc = {
        "arm": "Crustcrawler AX-12 Smart Arm, 4 joints (shoulder, elbow, wrist, hand)",
        "servos": f"Dynamixel AX-12+ ids {list(rig.servo_ids)} on {rig.servo_port}",
        "emg": f"{rig.emg} ({', '.join(source.channel_names)}) at {source.sample_rate_hz} Hz",
        "force": rig.force,
    }
    return _Devices(
        bus, source, force_sensor or _NoForce(), None, None, json.dumps(desc, sort_keys=True)
    )


@contextlib.contextmanager
def realtime_priority(priority: int) -> Iterator[None]:
    """Run the calling thread under SCHED_FIFO at ``priority`` (1-99) inside the block.

    Needs the privilege to (root or CAP_SYS_NICE); without it a warning is logged and the
    loop runs at normal priority. ``priority`` 0 changes nothing.
    """
    if priority <= 0 or not hasattr(os, "sched_setscheduler"):
        yield
        return
    try:
        old = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as e:
        log.warning(
            "real-time priority %d not granted (%s); running at normal priority",
            priority,
            e.strerror,
        )
        yield
        return
    try:
        yield
    finally:
        os.sched_setscheduler(0, old[0], old[1])


def warm_up(learner: OnlineLearner) -> None:
    """Run one step on a copy of the learner, so compiling its kernels happens before the
    first real-time step and not inside it."""
    copy = getattr(learner, "copy", None)
    if copy is None:
        return
    twin = copy()
    twin.step(np.zeros(32), np.zeros(4))


def record_trial(
    config: RecordConfig,
    rig: RigConfig,
    path: str | Path,
    force: bool = False,
    learner: OnlineLearner | None = None,
    on_step: Callable[[int], None] | None = None,
    on_display: Callable[[int, tuple[int, ...], bool], None] | None = None,
    on_devices: Callable[[Any], None] | None = None,
    stop: threading.Event | None = STOP,
    observer: Callable[[str, bytes, int], None] | None = None,
) -> LoopResult:
    """Record one trial on the rig ``rig`` describes; the file is complete when this returns.

    A device failure the loop cannot ride out (the servo bus unplugged) ends the trial: the
    fault is recorded, the file finished, and ``LoopResult.device_error`` says what failed.
    ``on_devices`` is called with the built devices before the loop starts (tests and
    benchmarks inject faults through it). ``observer`` sees every message written (topic,
    serialized message, log time), e.g. a live rerun view.
    """
    check_rig(config, rig)
    if config.switching != "fixed" and learner is None:
        raise ConfigError(f"{config.switching} switching needs a learner")
    if rig.is_default() and on_display is None:
        return record_sim_trial(
            config, path, force=force, learner=learner, on_step=on_step, observer=observer
        )
    if config.rig == "mtt":
        # the real rig's clock: log times are wall-clock nanoseconds since the Unix epoch
        config = dataclasses.replace(config, epoch_ns=time.time_ns(), trial_spacing_s=0.0)
    if learner is not None:
        warm_up(learner)
    devices = _build(config, rig)
    try:
        meta = metadata(config, devices.description)
        meta["rig_config"] = {"json": rig.to_json()}
        if learner is not None and hasattr(learner.config, "to_json"):
            meta["learner"] = {"json": learner.config.to_json()}  # type: ignore[attr-defined]
        rec = open_recorder(config, path, meta, learner is not None, force, observer)
        loop = RigLoop(
            config,
            devices.bus,
            devices.emg,
            devices.force,
            rec,
            world=devices.world,
            learner=learner,
            on_step=on_step,
            on_display=on_display,
        )
        if stop is not None:
            loop.stop_when(stop)
        if on_devices is not None:
            on_devices(devices)
        try:
            with realtime_priority(rig.rt_priority if config.realtime else 0):
                result = loop.run()
        finally:
            rec.finish()
    finally:
        devices.close()
    return result


def record_trials(
    configs: list[RecordConfig],
    rig: RigConfig,
    out_dir: str | Path,
    force: bool = False,
    learner: OnlineLearner | None = None,
    on_trial: Callable[[str, LoopResult], None] | None = None,
    on_display: Callable[[int, tuple[int, ...], bool], None] | None = None,
    observer: Callable[[str, bytes, int], None] | None = None,
) -> list[tuple[str, LoopResult]]:
    """Record trials one after another (a learner carries on from trial to trial).

    Stops after a trial that a device failure ended. Every output is checked first.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise RecordingError(f"{out} exists and is not a directory")
    output_dir(out)
    paths = [trial_path(out, c.trial) for c in configs]
    check_outputs(paths, force)  # a FIFO or symlink where a trial goes: refused, --force or not
    for c in configs:
        check_rig(c, rig)
    output_dir(out)
    results: list[tuple[str, LoopResult]] = []
    for c, p in zip(configs, paths, strict=True):
        if STOP.is_set():
            break
        res = record_trial(
            c, rig, p, force=force, learner=learner, on_display=on_display, observer=observer
        )
        results.append((str(p), res))
        if on_trial is not None:
            on_trial(str(p), res)
        if res.device_error:
            break
    return results
