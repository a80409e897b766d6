"""The NI-DAQmx EMG source, run through the real nidaqmx Task and stream reader.

No NI driver is installed here, so the library's interpreter seam (the object every Task
delegates its DAQmx C calls to) is given an interpreter that behaves like a continuously
acquiring DAQ: a hardware sample counter, a circular buffer that is overwritten when the
reader falls behind, DAQmx's error codes for overwritten samples and timeouts, and the
read position attributes.
"""

from __future__ import annotations

import numpy as np
import pytest

nidaqmx = pytest.importorskip("nidaqmx")

from nidaqmx import utils as daq_utils  # noqa: E402
from nidaqmx._base_interpreter import BaseInterpreter  # noqa: E402
from nidaqmx.constants import AcquisitionType, OverwriteMode, ReadRelativeTo  # noqa: E402
from nidaqmx.errors import DaqReadError  # noqa: E402

from dynswitch.capture.devices.emg_sources import (  # noqa: E402
    DAQ_READ_TIMEOUT,
    DAQ_SAMPLES_OVERWRITTEN,
    NidaqEmgSource,
    open_emg,
    parse_emg_spec,
)
from dynswitch.schemas.errors import ConfigError, DeviceError  # noqa: E402

ATTR_OVERWRITE = 0x1211
ATTR_RELATIVE_TO = 0x190A
ATTR_OFFSET = 0x190B
ATTR_TOTAL_ACQUIRED = 0x192A
ATTR_NUM_CHANS = 0x217B
ATTR_AVAIL = 0x1223
ATTR_BUF_SIZE = 0x186C


def signal(channel: int, index: np.ndarray) -> np.ndarray:
    """What the fake DAQ digitises: a value that encodes channel and sample index."""
    return channel + index * 1e-6


class DaqInterpreter(BaseInterpreter):
    """A continuously acquiring DAQ behind the nidaqmx interpreter interface.

    Acquisition advances when the test says so (``acquire``), when a read needs samples that
    the clock would deliver within the read's timeout (``rate_while_waiting``), and a little
    each time the host polls how much is available.
    """

    __slots__ = ("__dict__",)

    def __init__(self) -> None:
        self.tasks: dict[int, dict] = {}
        self.calls: list[str] = []
        self.stalled = False

    # -- the DAQ ----------------------------------------------------------------------------
    def acquire(self, n: int) -> None:
        for t in self.tasks.values():
            if t["running"]:
                t["acquired"] += n

    def _task(self, handle: int) -> dict:
        return self.tasks[handle]

    # -- task lifecycle ---------------------------------------------------------------------
    def create_task(self, session_name):
        handle = len(self.tasks) + 1
        self.tasks[handle] = {
            "name": session_name,
            "chans": [],
            "acquired": 0,
            "read_pos": 0,
            "running": False,
            "attrs": {
                ATTR_OVERWRITE: OverwriteMode.DO_NOT_OVERWRITE_UNREAD_SAMPLES.value,
                ATTR_RELATIVE_TO: ReadRelativeTo.CURRENT_READ_POSITION.value,
                ATTR_OFFSET: 0,
            },
            "closed": False,
        }
        self.calls.append("create_task")
        return handle, True

    def hash_task_handle(self, task_handle):
        return hash(task_handle)

    def get_task_attribute_string(self, task, attribute):
        if attribute == 0x1276:
            return self._task(task)["name"]
        return ""

    def create_ai_voltage_chan(
        self,
        task,
        physical_channel,
        name_to_assign_to_channel,
        terminal_config,
        min_val,
        max_val,
        units,
        custom_scale_name,
    ):
        self._task(task)["chans"].extend(daq_utils.unflatten_channel_string(physical_channel))
        self._task(task)["range"] = (min_val, max_val)
        self.calls.append(f"create_ai_voltage_chan {physical_channel}")

    def internal_get_last_created_chan(self):
        return ""

    def cfg_samp_clk_timing(self, task, rate, source, active_edge, sample_mode, samps_per_chan):
        t = self._task(task)
        t["rate"] = rate
        t["mode"] = sample_mode
        t["buffer"] = samps_per_chan
        self.calls.append(f"cfg_samp_clk_timing {rate} {sample_mode}")

    def start_task(self, task):
        self._task(task)["running"] = True
        self.calls.append("start_task")

    def stop_task(self, task):
        self._task(task)["running"] = False
        self.calls.append("stop_task")

    def clear_task(self, task):
        self._task(task)["closed"] = True
        self.calls.append("clear_task")

    # -- attributes -------------------------------------------------------------------------
    def set_read_attribute_int32(self, task, attribute, value):
        self._task(task)["attrs"][attribute] = value

    def get_read_attribute_int32(self, task, attribute):
        return self._task(task)["attrs"][attribute]

    def get_read_attribute_uint32(self, task, attribute):
        t = self._task(task)
        if attribute == ATTR_NUM_CHANS:
            return len(t["chans"])
        if attribute == ATTR_AVAIL:
            t["acquired"] += 20  # the clock runs while the host polls
            return min(t["acquired"] - t["read_pos"], t["buffer"])
        raise NotImplementedError(hex(attribute))

    def get_read_attribute_uint64(self, task, attribute):
        if attribute == ATTR_TOTAL_ACQUIRED:
            return self._task(task)["acquired"]
        raise NotImplementedError(hex(attribute))

    def get_buffer_attribute_uint32(self, task, attribute):
        if attribute == ATTR_BUF_SIZE:
            return self._task(task)["buffer"]
        raise NotImplementedError(hex(attribute))

    # -- reading ----------------------------------------------------------------------------
    def read_analog_f64(self, task, num_samps_per_chan, timeout, fill_mode, read_array):
        t = self._task(task)
        a = t["attrs"]
        if a[ATTR_RELATIVE_TO] == ReadRelativeTo.FIRST_SAMPLE.value:
            start = a[ATTR_OFFSET]
        else:
            start = t["read_pos"] + a[ATTR_OFFSET]
        end = start + num_samps_per_chan
        if end > t["acquired"]:
            can_wait = int(timeout * t["rate"])
            if self.stalled or end - t["acquired"] > can_wait:
                raise DaqReadError(
                    "Wait Until Done did not indicate that the task was done "
                    "within the specified timeout.",
                    DAQ_READ_TIMEOUT,
                    0,
                )
            t["acquired"] = end  # the samples arrive while the read waits
        if start < t["acquired"] - t["buffer"]:
            raise DaqReadError(
                "Attempted to read samples that are no longer available. The requested sample "
                "was previously available, but has since been overwritten.",
                DAQ_SAMPLES_OVERWRITTEN,
                0,
            )
        idx = np.arange(start, end)
        assert fill_mode == 0  # GROUP_BY_CHANNEL
        assert read_array.shape == (len(t["chans"]), num_samps_per_chan)
        for c in range(len(t["chans"])):
            read_array[c, :] = signal(c, idx)
        t["read_pos"] = end
        self.calls.append(f"read_analog_f64 {start} {num_samps_per_chan}")
        return read_array, num_samps_per_chan


DaqInterpreter.__abstractmethods__ = frozenset()  # the rest of DAQmx is not needed


@pytest.fixture
def daq(monkeypatch):
    interp = DaqInterpreter()
    monkeypatch.setattr(daq_utils, "_select_interpreter", lambda *a, **k: interp)
    return interp


def test_continuous_acquisition_is_configured_and_blocks_are_contiguous(daq):
    src = NidaqEmgSource("Dev1/ai0:2", force_channel="Dev1/ai3")
    src.start()
    t = daq.tasks[1]
    assert t["chans"] == ["Dev1/ai0", "Dev1/ai1", "Dev1/ai2", "Dev1/ai3"]
    assert t["mode"] == AcquisitionType.CONTINUOUS.value and t["rate"] == 2000.0
    assert t["buffer"] == 20000
    assert t["attrs"][ATTR_OVERWRITE] == OverwriteMode.OVERWRITE_UNREAD_SAMPLES.value
    assert t["acquired"] >= 50  # start() waited for a block and the lead
    force = src.force_sensor()
    expect = 0
    for _ in range(30):
        b = src.read(40)
        assert b.first_index == expect and b.gap == 0
        assert b.samples.shape == (3, 40)
        idx = np.arange(expect, expect + 40)
        for c in range(3):
            np.testing.assert_allclose(b.samples[c], signal(c, idx))
        assert force.read() == pytest.approx(float(signal(3, idx).mean()))
        expect += 40
    src.stop()
    assert t["closed"] and not t["running"]


def test_overwritten_buffer_is_a_recorded_gap_and_indices_stay_true(daq):
    src = NidaqEmgSource("Dev1/ai0:2", buffer_s=1.0)
    src.start()
    first = src.read(40)
    assert first.first_index == 0
    daq.acquire(5000)  # the host stalls for 2.5 s: more than the 1 s buffer
    b = src.read(40)
    acquired = daq.tasks[1]["acquired"]
    assert b.gap > 0 and src.overruns == 1 and src.gaps == b.gap
    assert b.first_index == 40 + b.gap
    # the samples are the ones the DAQ took at those indices: nothing was shifted
    idx = np.arange(b.first_index, b.first_index + 40)
    np.testing.assert_allclose(b.samples[0], signal(0, idx))
    assert b.first_index >= acquired - 2000  # it jumped to what the buffer still held
    # reading carries on from the current position, contiguous again
    c = src.read(40)
    assert c.gap == 0 and c.first_index == b.first_index + 40
    assert daq.tasks[1]["attrs"][ATTR_RELATIVE_TO] == ReadRelativeTo.CURRENT_READ_POSITION.value
    src.stop()


def test_a_dead_daq_raises_a_device_error_and_is_released(daq):
    src = NidaqEmgSource("Dev1/ai0:2", read_timeout_s=0.05)
    src.start()
    daq.stalled = True
    buffered = daq.tasks[1]["acquired"] // 40  # blocks the buffer already holds
    for _ in range(buffered):
        src.read(40)
    with pytest.raises(DeviceError, match="no samples for 0.05 s"):
        src.read(40)
    src.stop()
    assert daq.tasks[1]["closed"]


def test_specs_are_parsed_and_refused_with_reasons():
    assert parse_emg_spec("nidaq:Dev1/ai0:2").target == "Dev1/ai0:2"
    assert parse_emg_spec("lsl:BagnoliEMG").kind == "lsl"
    for bad in ("nidaq:", "nidaq:Dev1", "usb:1", "lsl:"):
        with pytest.raises(ConfigError):
            parse_emg_spec(bad)
    with pytest.raises(ConfigError, match="3 EMG channels"):
        NidaqEmgSource("Dev1/ai0:1")
    with pytest.raises(ConfigError, match="NI-DAQmx EMG"):
        open_emg("lsl:X", "nidaq:Dev1/ai3")
    src, force = open_emg("nidaq:Dev1/ai0:2", "nidaq:Dev1/ai3")
    assert force is not None and src.force_channel == "Dev1/ai3"
