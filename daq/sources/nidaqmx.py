"""The ``nidaqmx`` source: IEPE sensors on NI-DAQmx hardware (the ``ni`` extra).

NOT TESTED ON HARDWARE HERE. The mapping from the configuration to the driver's calls (channel
names, IEPE excitation current, sensitivities and their units, ranges, sample rate, buffer size)
and the reading (sample counters, buffer overflow) are tested against a fake task object
(tests/test_sources.py); the driver itself, a chassis and sensors were not available.

The configuration (``rig acquire --source nidaqmx --ni-config DAQ.toml``), SI throughout::

    [task]
    sample_rate_Hz = 25600.0
    buffer_size = 256000          # the driver's input buffer, samples per channel (default 10 s)
    read_block_s = 0.1            # what one read takes, at least
    terminal_config = "pseudo_diff"
    bearing = "B7007C"

    [[channels]]
    physical = "cDAQ1Mod1/ai0"
    name = "force"
    role = "hammer_force"         # IEPE force sensor (NI: add_ai_force_iepe_chan)
    sensitivity = 0.00225         # V/N (sent to the driver as 2.25 mV/N)
    iepe_current_A = 0.002        # excitation current (default 0.004 A)
    range_min = -2222.0           # N
    range_max = 2222.0
    location = "nose"
    sensor = "PCB 086C03 SN 12345"

    [[channels]]                  # IEPE accelerometer (add_ai_accel_chan), V/(m/s^2)
    physical = "cDAQ1Mod1/ai1"    # (sent as mV/g with g = 9.80665 m/s^2)
    name = "acc_front"
    role = "acceleration"
    sensitivity = 0.0102
    range_min = -490.0
    range_max = 490.0

    [[channels]]                  # eddy-current probe driver: a voltage (add_ai_voltage_chan),
    physical = "cDAQ1Mod2/ai0"    # V/m; the source divides by the sensitivity
    name = "disp_nose_x"
    role = "displacement"
    sensitivity = 7874.0
    range_min = -0.00127
    range_max = 0.00127

Sample counters count the samples read per channel since the task started; after a buffer
overflow (DAQmx error -200279) the task is restarted, the counter jumps by the samples the
driver acquired but could not keep, and the next block carries ``FLAG_OVERFLOW``. Times: the
first sample is placed at the host time the task was started (the card's clock is not related to
the computer's), so absolute times are good to a few milliseconds, relative times exactly.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from daq.plan import _Table
from daq.sources.base import (
    FLAG_OVERFLOW,
    SIGNAL,
    BaseSource,
    ChannelInfo,
    SourceBlock,
    SourceOutput,
)
from rigsim.errors import ConfigError, DriverError
from rigsim.tomlfile import read_toml

G_M_PER_S2 = 9.80665
OVERFLOW_ERROR = -200279
_UNITS = {"hammer_force": ("N", "V/N"), "acceleration": ("m/s^2", "V/(m/s^2)"),
          "displacement": ("m", "V/m")}
_TERMINALS = {"pseudo_diff": ("PSEUDO_DIFF", "PSEUDODIFFERENTIAL"),
              "differential": ("DIFF", "DIFFERENTIAL"), "rse": ("RSE",), "nrse": ("NRSE",),
              "default": ("DEFAULT",)}


def load_config(path: str | Path) -> dict:
    """Read and check the DAQ configuration; one ConfigError naming the key for any mistake."""
    path = Path(path)
    document = read_toml(path, "DAQ configuration")
    top = _Table(document, str(path), "")
    top.allow("task", "channels")
    task = top.table("task")
    task.allow("sample_rate_Hz", "buffer_size", "read_block_s", "terminal_config", "bearing")
    rate = task.number("sample_rate_Hz", minimum=0.0, exclusive_minimum=True, maximum=10e6)
    buffer_size = task.data.get("buffer_size", int(10 * rate))
    if isinstance(buffer_size, bool) or not isinstance(buffer_size, int) or buffer_size < 1:
        raise ConfigError(f"{task.where}: buffer_size = {buffer_size!r} must be a whole number "
                          "of samples >= 1")
    config = {
        "path": str(path),
        "sample_rate_Hz": rate,
        "buffer_size": buffer_size,
        "read_block_s": task.number("read_block_s", default=0.1, minimum=0.0,
                                    exclusive_minimum=True, maximum=10.0),
        "terminal_config": task.string("terminal_config", default="pseudo_diff",
                                       choices=tuple(_TERMINALS)),
        "bearing": task.string("bearing", default="B7007C"),
        "channels": [],
    }
    if config["buffer_size"] < config["read_block_s"] * rate:
        raise ConfigError(f"{task.where}: buffer_size = {buffer_size} is smaller than one read "
                          f"({config['read_block_s'] * rate:g} samples)")
    for table in top.array_of_tables("channels"):
        table.allow("physical", "name", "role", "unit", "sensitivity", "sensitivity_unit",
                    "iepe_current_A", "range_min", "range_max", "location", "direction", "sensor")
        role = table.string("role", choices=tuple(_UNITS))
        unit, sensitivity_unit = _UNITS[role]
        given_unit = table.string("unit", default=unit)
        if given_unit != unit:
            raise ConfigError(f"{table.where}: unit = {given_unit!r}: a {role} channel is in "
                              f"{unit!r}")
        range_min = table.number("range_min")
        range_max = table.number("range_max")
        if not range_min < range_max:
            raise ConfigError(f"{table.where}: range_min = {range_min:g} must be below "
                              f"range_max = {range_max:g}")
        iepe = role != "displacement"
        current = table.number("iepe_current_A", default=0.004 if iepe else None,
                               minimum=0.0, exclusive_minimum=True, maximum=0.02)
        if not iepe and current is not None:
            raise ConfigError(f"{table.where}: iepe_current_A: a displacement probe driver is "
                              "not an IEPE sensor")
        config["channels"].append({
            "physical": table.string("physical"), "name": table.string("name"), "role": role,
            "unit": unit,
            "sensitivity": table.number("sensitivity", minimum=0.0, exclusive_minimum=True),
            "sensitivity_unit": table.string("sensitivity_unit", default=sensitivity_unit,
                                             choices=(sensitivity_unit,)),
            "iepe_current_A": current, "range_min": range_min, "range_max": range_max,
            "location": table.string("location", default=""),
            "direction": table.string("direction", default=""),
            "sensor": table.string("sensor", default="")})
    names = [c["name"] for c in config["channels"]]
    if not names:
        raise ConfigError(f"{path}: 'channels' is empty")
    if len(set(names)) != len(names):
        raise ConfigError(f"{path}: channel names repeat: {names}")
    return config


class NidaqmxSource(BaseSource):
    """One NI-DAQmx task with every channel of the configuration (see the module docstring).

    ``driver``: the ``nidaqmx`` module, or an object with its ``Task`` and ``constants`` (the
    tests pass a fake); None imports the real one when the source starts.
    """

    name = "nidaqmx"
    paced = True

    def __init__(self, config_path: str | Path, *, driver=None):
        self.config = load_config(config_path)
        self.bearing = self.config["bearing"]
        self._driver = driver
        self._load_driver()  # no driver: say so now, in one line
        self._task = None
        self._counter = 0
        self._flags = 0
        self._t_start_s = 0.0
        self.calls: list[tuple[str, dict]] = []  # the channel calls made, for the description

    def channels(self) -> list[ChannelInfo]:
        fs = self.config["sample_rate_Hz"]
        return [ChannelInfo(name=c["name"], role=c["role"], unit=c["unit"], kind=SIGNAL,
                            sample_rate_Hz=fs, location=c["location"], direction=c["direction"],
                            sensor=c["sensor"], source=f"nidaqmx {c['physical']}",
                            sensitivity=c["sensitivity"], sensitivity_unit=c["sensitivity_unit"],
                            range_min=c["range_min"], range_max=c["range_max"])
                for c in self.config["channels"]]

    def description(self) -> dict:
        return {"source": "nidaqmx", "bearing": self.bearing, "daq": self.config,
                "driver_calls": [[name, kwargs] for name, kwargs in self.calls]}

    # ---- driver ------------------------------------------------------------------------------
    def _load_driver(self):
        if self._driver is not None:
            return self._driver
        try:
            import nidaqmx
            import nidaqmx.constants
        except ImportError:
            raise DriverError("the nidaqmx source needs the nidaqmx package and NI-DAQmx: pip "
                              "install 'bearing-rig[ni]' and install NI's driver") from None
        self._driver = nidaqmx
        return nidaqmx

    def start(self, t0_ns: int) -> None:
        super().start(t0_ns)
        driver = self._load_driver()
        const = driver.constants
        try:
            task = driver.Task()
        except Exception as exc:  # noqa: BLE001 -- the driver's DaqError / missing library
            raise DriverError(f"NI-DAQmx: cannot create a task: {_one_line(exc)}") from None
        self._task = task
        try:
            terminal = _enum(const.TerminalConfiguration, *_TERMINALS[self.config["terminal_config"]])
            for c in self.config["channels"]:
                self._add_channel(task, const, c, terminal)
            rate = self.config["sample_rate_Hz"]
            task.timing.cfg_samp_clk_timing(rate, sample_mode=_enum(const.AcquisitionType,
                                                                    "CONTINUOUS"),
                                            samps_per_chan=self.config["buffer_size"])
            task.in_stream.input_buf_size = self.config["buffer_size"]
            self._t_start_s = (time.time_ns() - t0_ns) / 1e9
            task.start()
        except Exception as exc:  # noqa: BLE001 -- a device that is absent or refuses a setting
            self._close_task()
            raise DriverError(f"NI-DAQmx: {_one_line(exc)}") from None

    def _add_channel(self, task, const, c: dict, terminal) -> None:
        common = {"physical_channel": c["physical"], "name_to_assign_to_channel": c["name"],
                  "terminal_config": terminal}
        excitation = {"current_excit_source": _enum(const.ExcitationSource, "INTERNAL"),
                      "current_excit_val": c["iepe_current_A"]}
        if c["role"] == "hammer_force":
            name = "add_ai_force_iepe_chan"
            kwargs = {**common, "min_val": c["range_min"], "max_val": c["range_max"],
                      "units": _enum(const.ForceUnits, "NEWTONS"),
                      "sensitivity": c["sensitivity"] * 1e3,  # V/N -> mV/N
                      "sensitivity_units": _enum(const.ForceIEPESensorSensitivityUnits,
                                                 "MILLIVOLTS_PER_NEWTON", "M_VOLTS_PER_NEWTON"),
                      **excitation}
        elif c["role"] == "acceleration":
            name = "add_ai_accel_chan"
            kwargs = {**common, "min_val": c["range_min"], "max_val": c["range_max"],
                      "units": _enum(const.AccelUnits, "METERS_PER_SECOND_SQUARED"),
                      "sensitivity": c["sensitivity"] * 1e3 * G_M_PER_S2,  # V/(m/s^2) -> mV/g
                      "sensitivity_units": _enum(const.AccelSensitivityUnits,
                                                 "MILLIVOLTS_PER_G", "M_VOLTS_PER_G"),
                      **excitation}
        else:  # the probe driver's output voltage; scaled to metres in read()
            name = "add_ai_voltage_chan"
            low, high = sorted((c["range_min"] * c["sensitivity"],
                                c["range_max"] * c["sensitivity"]))
            kwargs = {**common, "min_val": low, "max_val": high,
                      "units": _enum(const.VoltageUnits, "VOLTS")}
        getattr(task.ai_channels, name)(**kwargs)
        self.calls.append((name, {k: _plain(v) for k, v in kwargs.items()}))

    def read(self, timeout_s: float = 0.1) -> SourceOutput:
        task = self._task
        fs = self.config["sample_rate_Hz"]
        block = max(1, round(self.config["read_block_s"] * fs))
        try:
            available = int(task.in_stream.avail_samp_per_chan)
            if available < block:
                time.sleep(min(timeout_s, (block - available) / fs))
                return SourceOutput()
            data = task.read(number_of_samples_per_channel=available, timeout=timeout_s + 1.0)
        except Exception as exc:  # noqa: BLE001 -- DaqError: overflow is recoverable, else fail
            if getattr(exc, "error_code", None) == OVERFLOW_ERROR:
                self._recover_overflow()
                return SourceOutput()
            raise DriverError(f"NI-DAQmx read failed: {_one_line(exc)}") from None
        data = np.asarray(data, dtype=np.float64).reshape(len(self.config["channels"]), -1)
        host = time.time_ns()
        out = SourceOutput()
        t_first = self._t_start_s + self._counter / fs
        for c, samples in zip(self.config["channels"], data):
            if c["role"] == "displacement":
                samples = samples / c["sensitivity"]
            out.blocks.append(SourceBlock(c["name"], self._counter, samples, host,
                                          flags=self._flags, t_first_s=t_first))
        self._counter += data.shape[1]
        self._flags = 0
        return out

    def _recover_overflow(self) -> None:
        """The buffer overran: restart, and let the counter jump by what the card acquired."""
        task = self._task
        try:
            acquired = int(task.in_stream.total_samp_per_chan_acquired)
        except Exception:  # noqa: BLE001 -- unknown: the jump is then unknown too
            acquired = self._counter
        task.stop()
        task.start()
        self._counter = max(self._counter, acquired)
        self._flags = FLAG_OVERFLOW

    def stop(self) -> None:
        self._close_task()

    def _close_task(self) -> None:
        task, self._task = self._task, None
        if task is None:
            return
        for method in ("stop", "close"):
            try:
                getattr(task, method)()
            except Exception:  # noqa: BLE001, S110 -- closing: nothing more to do
                pass


def _enum(enum_type, *names):
    """The first of ``names`` the driver's enum has (its names changed between releases)."""
    for name in names:
        if hasattr(enum_type, name):
            return getattr(enum_type, name)
    raise DriverError(f"NI-DAQmx: this nidaqmx has none of {', '.join(names)} in "
                      f"{getattr(enum_type, '__name__', enum_type)}")


def _plain(value):
    return getattr(value, "name", value)


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__

