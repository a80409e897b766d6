"""EMG sources of the real rig, behind the loop's ``EmgSource`` interface.

Every source delivers contiguous blocks of samples at 2 kHz, each with the index of its first
sample; samples the source lost (a DAQ buffer overwritten because the host fell behind, a
network stream that dropped data) advance the index and are reported as the block's ``gap``,
never papered over.

- :class:`NidaqEmgSource`: an NI DAQ (the paper's PCI-6259) through NI-DAQmx, continuous
  hardware-timed acquisition read with the multichannel stream reader; the grip-force sensor
  may be one more analog channel of the same task (:meth:`NidaqEmgSource.force_sensor`).
- :class:`LslEmgSource`: any Lab Streaming Layer stream (an amplifier's LSL app).
- The simulated source lives with the simulated rig (``sim.world.SimEmgSource``).
"""

from __future__ import annotations

import logging
import re
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...schemas.errors import ConfigError, DeviceError
from ..emg import CHANNELS
from .interfaces import EmgBlock

log = logging.getLogger(__name__)

# NI-DAQmx error codes the source handles
DAQ_SAMPLES_OVERWRITTEN = -200279  # the requested samples were overwritten in the buffer
DAQ_READ_TIMEOUT = -200284  # the requested samples did not arrive within the timeout


@dataclass(frozen=True)
class EmgSpec:
    """A parsed ``--emg`` value: ``kind`` is ``sim``, ``nidaq`` or ``lsl``; ``target`` the
    physical channels (``Dev1/ai0:2``) or the LSL stream name."""

    kind: str
    target: str = ""


def parse_emg_spec(spec: str) -> EmgSpec:
    """``"sim"``, ``"nidaq:Dev1/ai0:2"`` or ``"lsl:NAME"`` -> :class:`EmgSpec`."""
    if spec == "sim":
        return EmgSpec("sim")
    kind, _, target = spec.partition(":")
    if kind == "nidaq" and re.fullmatch(r"[^/\s]+/ai\d+(:\d+)?", target):
        return EmgSpec("nidaq", target)
    if kind == "lsl" and target:
        return EmgSpec("lsl", target)
    raise ConfigError(f"EMG source {spec!r}: expected sim, nidaq:DEV/aiA:B or lsl:NAME")


def physical_channel_count(channels: str) -> int:
    """``Dev1/ai0:2`` -> 3 (a NI-DAQmx physical channel range)."""
    m = re.fullmatch(r"[^/\s]+/ai(\d+)(?::(\d+))?", channels)
    if m is None:
        raise ConfigError(f"not a DAQ analog input range: {channels!r}")
    a = int(m.group(1))
    b = int(m.group(2)) if m.group(2) is not None else a
    return abs(b - a) + 1


class _BlockForce:
    """The grip-force sensor on a DAQ channel: the mean of the last block, in volts."""

    def __init__(self) -> None:
        self.value_v = 0.0

    def read(self) -> float:
        return self.value_v


class NidaqEmgSource:
    """EMG (and optionally the grip-force sensor) from an NI DAQ through NI-DAQmx.

    Args:
        channels: physical EMG channels, e.g. ``Dev1/ai0:2`` (extensor, flexor, switch).
        sample_rate_hz: the DAQ's sample clock.
        force_channel: e.g. ``Dev1/ai3``; read in the same task, one more row.
        min_v, max_v: input range in volts.
        buffer_s: the driver's buffer; falling further behind than this loses samples.
        read_timeout_s: how long a read waits for its samples before the source fails.
        lead_s: :meth:`start` returns once one block and this much more has been acquired,
            so the loop's first steps find their samples waiting.
    """

    def __init__(
        self,
        channels: str,
        sample_rate_hz: float = 2000.0,
        force_channel: str | None = None,
        min_v: float = -10.0,
        max_v: float = 10.0,
        buffer_s: float = 10.0,
        read_timeout_s: float = 0.1,
        lead_s: float = 0.005,
        block: int = 40,
    ) -> None:
        n = physical_channel_count(channels)
        if n != len(CHANNELS):
            raise ConfigError(
                f"{channels}: {n} channels; the rig uses {len(CHANNELS)} EMG channels"
            )
        self.channels = channels
        self.channel_names = CHANNELS
        self.sample_rate_hz = float(sample_rate_hz)
        self.force_channel = force_channel
        self.min_v, self.max_v = min_v, max_v
        self.buffer_samples = int(buffer_s * sample_rate_hz)
        self.read_timeout_s = read_timeout_s
        self.lead_samples = block + int(lead_s * sample_rate_hz)
        self.next_index = 0  # index of the next sample to deliver
        self.gaps = 0  # samples lost so far
        self.overruns = 0  # times the buffer was overwritten before being read
        self._force = _BlockForce() if force_channel else None
        self._task: Any = None
        self._reader: Any = None
        self._buf: np.ndarray | None = None

    def force_sensor(self) -> _BlockForce | None:
        """The force sensor on the DAQ's extra channel, or None without one."""
        return self._force

    def start(self) -> None:
        """Create the task, start continuous acquisition, wait for the first block."""
        try:
            import nidaqmx
            from nidaqmx.constants import AcquisitionType, OverwriteMode
            from nidaqmx.stream_readers import AnalogMultiChannelReader
        except ImportError:
            raise DeviceError("NI-DAQmx EMG needs nidaqmx: pip install 'dynswitch[rig]'") from None
        try:
            task = nidaqmx.Task("dynswitch-emg")
        except Exception as e:  # the library raises its own errors, or OSError without a driver
            raise DeviceError(f"NI-DAQmx: cannot create a task ({_first_line(e)})") from None
        self._task = task
        try:
            task.ai_channels.add_ai_voltage_chan(
                self.channels, min_val=self.min_v, max_val=self.max_v
            )
            if self.force_channel:
                task.ai_channels.add_ai_voltage_chan(
                    self.force_channel, min_val=self.min_v, max_val=self.max_v
                )
            task.timing.cfg_samp_clk_timing(
                self.sample_rate_hz,
                sample_mode=AcquisitionType.CONTINUOUS,
                samps_per_chan=self.buffer_samples,
            )
            # when the host falls behind, keep the newest samples and count what was lost
            task.in_stream.overwrite = OverwriteMode.OVERWRITE_UNREAD_SAMPLES
            self._reader = AnalogMultiChannelReader(task.in_stream)
            task.start()
            deadline = time.monotonic() + max(1.0, 10 * self.read_timeout_s)
            while task.in_stream.avail_samp_per_chan < self.lead_samples:
                if time.monotonic() > deadline:
                    raise DeviceError(f"NI-DAQmx: no samples from {self.channels}")
                time.sleep(0.001)
        except DeviceError:
            self.stop()
            raise
        except Exception as e:
            self.stop()
            raise DeviceError(f"NI-DAQmx {self.channels}: {_first_line(e)}") from None
        self.next_index = 0

    def read(self, n_samples: int) -> EmgBlock:
        """The next ``n_samples`` per channel, (3, n) volts; waits for them if need be."""
        from nidaqmx.constants import ReadRelativeTo
        from nidaqmx.errors import DaqError

        rows = len(CHANNELS) + (1 if self._force is not None else 0)
        if self._buf is None or self._buf.shape[1] != n_samples:
            self._buf = np.zeros((rows, n_samples))
        buf = self._buf
        gap = 0
        try:
            try:
                self._reader.read_many_sample(buf, n_samples, timeout=self.read_timeout_s)
            except DaqError as e:
                if e.error_code != DAQ_SAMPLES_OVERWRITTEN:
                    raise
                # fell behind by more than the buffer: jump to the oldest sample still there
                s = self._task.in_stream
                acquired = int(s.total_samp_per_chan_acquired)
                size = int(s.input_buf_size)  # the driver may have rounded the buffer
                oldest = acquired - size + n_samples  # with a block of slack
                gap = max(oldest - self.next_index, 0)
                s.relative_to = ReadRelativeTo.FIRST_SAMPLE
                s.offset = self.next_index + gap
                try:
                    self._reader.read_many_sample(buf, n_samples, timeout=self.read_timeout_s)
                finally:
                    s.relative_to = ReadRelativeTo.CURRENT_READ_POSITION
                    s.offset = 0
                self.overruns += 1
                self.gaps += gap
                log.warning("EMG: DAQ buffer overwritten, %d samples lost", gap)
        except DaqError as e:
            if e.error_code == DAQ_READ_TIMEOUT:
                raise DeviceError(
                    f"NI-DAQmx {self.channels}: no samples for {self.read_timeout_s} s"
                ) from None
            raise DeviceError(f"NI-DAQmx {self.channels}: {_first_line(e)}") from None
        first = self.next_index + gap
        self.next_index = first + n_samples
        if self._force is not None:
            self._force.value_v = float(buf[-1].mean())
            samples = buf[:-1].copy()
        else:
            samples = buf.copy()
        return EmgBlock(samples, first, gap)

    def stop(self) -> None:
        """Stop and release the task. Never raises."""
        task, self._task = self._task, None
        if task is None:
            return
        try:
            task.stop()
        except Exception as e:  # a failed device still has to be let go of
            log.warning("NI-DAQmx: stop failed: %s", _first_line(e))
        try:
            task.close()
        except Exception as e:
            log.warning("NI-DAQmx: close failed: %s", _first_line(e))


class LslEmgSource:
    """EMG from a Lab Streaming Layer stream (the first 3 channels, in volts).

    LSL carries no sample counter, so lost samples are found from the timestamps: a step
    between consecutive samples of more than 1.5 sample periods is a gap of the samples that
    would have filled it.

    Args:
        name: the stream's name (its ``name`` property).
        resolve_timeout_s: how long :meth:`start` looks for the stream.
        read_timeout_s: how long a read waits for its samples before the source fails.
        scale: multiplies the stream's values into volts at the DAQ (1 if already volts).
    """

    def __init__(
        self,
        name: str,
        resolve_timeout_s: float = 5.0,
        read_timeout_s: float = 0.5,
        scale: float = 1.0,
        lead_s: float = 0.005,
        block: int = 40,
    ) -> None:
        self.name = name
        self.channel_names = CHANNELS
        self.sample_rate_hz = 2000.0
        self.resolve_timeout_s = resolve_timeout_s
        self.read_timeout_s = read_timeout_s
        self.scale = scale
        self.lead_samples = block + int(lead_s * 2000.0)
        self.next_index = 0
        self.gaps = 0
        self._inlet: Any = None
        self._pending = np.zeros((0, len(CHANNELS)))
        self._stamps = np.zeros(0)
        self._last_stamp: float | None = None
        self._chunk: np.ndarray | None = None
        self._n_channels = 0

    def start(self) -> None:
        """Find the stream, open an inlet, wait for the first block."""
        try:
            import pylsl
        except ImportError:
            raise DeviceError("LSL EMG needs pylsl: pip install 'dynswitch[rig]'") from None
        found = pylsl.resolve_byprop("name", self.name, timeout=self.resolve_timeout_s)
        if not found:
            raise DeviceError(f"no LSL stream named {self.name!r} found")
        info = found[0]
        n_ch = info.channel_count()
        if n_ch < len(CHANNELS):
            raise DeviceError(f"LSL stream {self.name!r} has {n_ch} channels, the rig needs 3")
        rate = info.nominal_srate()
        if rate != 2000.0:
            raise DeviceError(
                f"LSL stream {self.name!r} runs at {rate} Hz; the rig's EMG is 2000 Hz"
            )
        self.sample_rate_hz = float(rate)
        self._n_channels = n_ch
        self._inlet = pylsl.StreamInlet(info, max_buflen=30, recover=False)
        try:
            self._inlet.open_stream(timeout=self.resolve_timeout_s)
        except Exception as e:  # pylsl raises its own timeout and lost errors
            raise DeviceError(f"LSL stream {self.name!r}: {_first_line(e)}") from None
        dtypes = {
            pylsl.cf_float32: np.float32,
            pylsl.cf_double64: np.float64,
            pylsl.cf_int16: np.int16,
            pylsl.cf_int32: np.int32,
        }
        fmt = info.channel_format()
        if fmt not in dtypes:
            raise DeviceError(f"LSL stream {self.name!r}: channel format {fmt} is not numeric")
        self._chunk = np.zeros((4096, n_ch), dtype=dtypes[fmt])
        self.next_index = 0
        self._last_stamp = None
        deadline = time.monotonic() + self.resolve_timeout_s
        while len(self._pending) < self.lead_samples:
            if time.monotonic() > deadline:
                raise DeviceError(f"LSL stream {self.name!r}: no samples")
            self._pull(0.01)

    def _pull(self, timeout: float) -> int:
        assert self._inlet is not None and self._chunk is not None
        try:
            _, stamps = self._inlet.pull_chunk(
                timeout=timeout, max_samples=self._chunk.shape[0], dest_obj=self._chunk
            )
        except Exception as e:  # the stream was lost
            raise DeviceError(f"LSL stream {self.name!r}: {_first_line(e)}") from None
        k = len(stamps)
        if k:
            got = self._chunk[:k, : len(CHANNELS)].astype(np.float64)
            self._pending = np.concatenate([self._pending, got])
            self._stamps = np.concatenate([self._stamps, np.asarray(stamps, dtype=np.float64)])
        return k

    def read(self, n_samples: int) -> EmgBlock:
        """The next ``n_samples`` per channel, (3, n); waits for them if need be."""
        deadline = time.monotonic() + self.read_timeout_s
        while len(self._pending) < n_samples:
            left = deadline - time.monotonic()
            if left <= 0:
                raise DeviceError(
                    f"LSL stream {self.name!r}: no samples for {self.read_timeout_s} s"
                )
            self._pull(min(left, 0.005))
        block = self._pending[:n_samples]
        stamps = self._stamps[:n_samples]
        self._pending = self._pending[n_samples:]
        self._stamps = self._stamps[n_samples:]
        # a gap before this block's first sample; gaps inside the block shift what follows
        period = 1.0 / self.sample_rate_hz
        prev = self._last_stamp if self._last_stamp is not None else stamps[0] - period
        steps = np.diff(np.concatenate([[prev], stamps])) / period
        lost = np.where(steps > 1.5, np.rint(steps) - 1, 0).astype(np.int64)
        gap = int(lost.sum())
        self._last_stamp = float(stamps[-1])
        if gap:
            self.gaps += gap
            log.warning("EMG: LSL stream lost %d samples", gap)
        first = self.next_index + gap
        self.next_index = first + n_samples
        return EmgBlock(block.T * self.scale, first, gap)

    def stop(self) -> None:
        """Close the inlet. Never raises."""
        inlet, self._inlet = self._inlet, None
        if inlet is not None:
            try:
                inlet.close_stream()
            except Exception as e:
                log.warning("LSL: close failed: %s", _first_line(e))


def open_emg(emg: str, force: str) -> tuple[Any, Any]:
    """Build the EMG source and the force sensor for ``--emg`` and ``--force`` values.

    Returns (source, force sensor or None for ``force == "none"``).
    """
    spec = parse_emg_spec(emg)
    force_channel = None
    if force.startswith("nidaq:"):
        if spec.kind != "nidaq":
            raise ConfigError("a DAQ force channel needs the NI-DAQmx EMG source")
        force_channel = force.split(":", 1)[1]
        if physical_channel_count(force_channel) != 1:
            raise ConfigError(f"force channel {force_channel!r}: one channel, e.g. Dev1/ai3")
    elif force != "none":
        raise ConfigError(f"force sensor {force!r}: expected nidaq:DEV/aiN or none")
    if spec.kind == "nidaq":
        src = NidaqEmgSource(spec.target, force_channel=force_channel)
        return src, src.force_sensor()
    if spec.kind == "lsl":
        return LslEmgSource(spec.target), None
    raise ConfigError("the simulated EMG source belongs to the simulated rig")


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__
