"""Small fake sources for the acquisition tests (never used by library code).

Their samples are known in closed form, so what the recorder writes can be checked exactly:
every fast channel carries its own sample counter as its value (``x[n] = n``) except the hammer,
which carries half-sine pulses of known peak force at known times.
"""
from __future__ import annotations

import math
import threading
import time

import numpy as np

from daq.monitor import BearingTemperature, SoakTracker
from daq.plan import Soak
from daq.sources.base import (
    SERIES,
    SIGNAL,
    BaseSource,
    ChannelInfo,
    RunRequest,
    SeriesChunk,
    SourceBlock,
    SourceOutput,
)

FS = 10_000.0
BLOCK = 1000
PULSE_S = 0.002


def channels(*, fs: float = FS) -> list[ChannelInfo]:
    return [ChannelInfo("hammer", "hammer_force", "N", SIGNAL, fs, location="nose",
                        range_min=-5000.0, range_max=5000.0, sensor="fake hammer"),
            ChannelInfo("disp_x", "displacement", "m", SIGNAL, fs, location="nose", direction="x",
                        range_min=-1e9, range_max=1e9, dtype="float64"),
            ChannelInfo("temp_front", "bearing_temperature", "degC", SERIES,
                        location="front_bearing"),
            ChannelInfo("temp_rear", "bearing_temperature", "degC", SERIES,
                        location="rear_bearing")]


def hammer_block(first: int, n: int, hit_times_s: list[float], peak_N: float,
                 t0_s: float = 0.0, fs: float = FS) -> np.ndarray:
    """Half-sine pulses of ``peak_N`` lasting PULSE_S at ``hit_times_s`` (session time)."""
    t = t0_s + (first + np.arange(n)) / fs
    x = np.zeros(n)
    for th in hit_times_s:
        if th + PULSE_S < t[0] or th > t[-1]:
            continue
        inside = (t >= th) & (t < th + PULSE_S)
        x[inside] = peak_N * np.sin(math.pi * (t[inside] - th) / PULSE_S)
    return x


class ProducingSource(BaseSource):
    """Like the simulator: makes each requested run on demand, in simulated time."""

    name = "fake-producing"
    paced = False

    def __init__(self, *, peak_N: float = 800.0, tau_s: float = 30.0, dt_s: float = 1.0):
        self.peak_N, self.tau_s, self.dt_s = peak_N, tau_s, dt_s
        self._lock = threading.Lock()
        self.time_s = 0.0
        self.temperature_C = 20.0
        self.setpoint_C = 20.0
        self.speed_rpm = 0.0
        self._request: RunRequest | None = None
        self._counter = 0
        self._end_counter = 0
        self._hits: list[float] = []
        self._soak: SoakTracker | None = None
        self._bearing = BearingTemperature(["temp_front", "temp_rear"])
        self.started = self.stopped = False
        self.requests: list[RunRequest] = []

    def channels(self):
        return channels()

    def start(self, t0_ns):
        super().start(t0_ns)
        self.started = True

    def stop(self):
        self.stopped = True

    def now_s(self):
        return self.time_s

    def send_setpoint(self, *, temperature_C=None, speed_rpm=None):
        with self._lock:
            if temperature_C is not None:
                self.setpoint_C = temperature_C
            if speed_rpm is not None:
                self.speed_rpm = speed_rpm
        return True

    def begin_run(self, request):
        with self._lock:
            self.requests.append(request)
            self._request = request
            self._counter = 0
            self._t_run = self.time_s
            if request.kind == "soak" and not request.record_signals:
                band = None if math.isnan(request.settle_band_C) else request.settle_band_C
                timeout = None if math.isnan(request.timeout_s) else request.timeout_s
                self._soak = SoakTracker(Soak(request.duration_s, band, request.settle_time_s,
                                              timeout), request.setpoint_temperature_C,
                                         self.time_s)
            elif request.kind == "impact":
                interval = request.hit_interval_s
                self._hits = [self.time_s + 0.1 + k * interval for k in range(request.n_hits)]
                self._end_counter = round((request.n_hits * interval) * FS)
            else:
                self._hits = []
                self._end_counter = round(request.duration_s * FS)
        return True

    def end_run(self):
        with self._lock:
            self._request = None
            self._soak = None

    def read(self, timeout_s=0.1):
        with self._lock:
            request = self._request
            if request is None:
                out = SourceOutput()
            elif request.kind == "soak" and not request.record_signals:
                out = self._soak_step()
            else:
                out = self._signal_step()
        if out.is_empty():
            time.sleep(0.002)
        return out

    def _soak_step(self) -> SourceOutput:
        if self._soak.done or self._soak.timed_out:
            return SourceOutput()
        self.time_s += self.dt_s
        self.temperature_C += (self.setpoint_C - self.temperature_C) * (1 - math.exp(-self.dt_s / self.tau_s))
        t = np.array([self.time_s])
        out = SourceOutput()
        for name, offset in (("temp_front", 0.05), ("temp_rear", -0.05)):
            v = np.array([self.temperature_C + offset])
            out.series.append(SeriesChunk(name, t, v))
            tb, Tb = self._bearing.update(name, t, v)
            self._soak.update(tb, Tb)
        out.run_complete = self._soak.done or self._soak.timed_out
        return out

    def _signal_step(self) -> SourceOutput:
        if self._counter >= self._end_counter:
            return SourceOutput()
        n = min(BLOCK, self._end_counter - self._counter)
        first = self._counter
        t_first = self._t_run + first / FS
        out = SourceOutput()
        host = time.time_ns()
        out.blocks.append(SourceBlock("hammer", first, hammer_block(
            first, n, self._hits, self.peak_N, self._t_run), host, t_first_s=t_first))
        out.blocks.append(SourceBlock("disp_x", first, first + np.arange(n, dtype=np.float64),
                                      host, t_first_s=t_first))
        self._counter += n
        self.time_s = self._t_run + self._counter / FS
        out.run_complete = self._counter >= self._end_counter
        return out


class StreamingSource(BaseSource):
    """Like a DAQ card: streams blocks in real time whatever is asked; accepts no setpoint.

    ``skip`` maps a block number to a number of samples the "driver" loses before it.
    ``hits_every_s``: hammer pulses of ``peak_N`` at this interval from t = 0.05 s.
    """

    name = "fake-streaming"
    paced = True

    def __init__(self, *, block=BLOCK, skip=None, hits_every_s=0.3, peak_N=800.0,
                 overload_block=None, realtime=True, n_signals=2, fail_after_blocks=None,
                 fs=FS, armed_by_run=False, with_series=True):
        self.block, self.skip = block, dict(skip or {})
        self.hits_every_s, self.peak_N = hits_every_s, peak_N
        self.overload_block = overload_block
        self.realtime = realtime
        self.fail_after_blocks = fail_after_blocks
        self.fs = fs
        self.armed = not armed_by_run  # False: streams only once a run has begun
        self.with_series = with_series
        self._counter = 0
        self._k = 0
        self._extra = [f"acc_{i}" for i in range(max(0, n_signals - 2))]

    def channels(self):
        fast = [c for c in channels(fs=self.fs) if self.with_series or c.kind == SIGNAL]
        return fast + [ChannelInfo(n, "acceleration", "m/s^2", SIGNAL, self.fs,
                                   range_min=-1e9, range_max=1e9) for n in self._extra]

    def start(self, t0_ns):
        super().start(t0_ns)
        self._wall0 = time.monotonic()

    def begin_run(self, request):
        if not self.armed:
            self.armed = True
            self._wall0 = time.monotonic()
        return False

    def read(self, timeout_s=0.1):
        if not self.armed:
            time.sleep(0.005)
            return SourceOutput()
        if self.fail_after_blocks is not None and self._k >= self.fail_after_blocks:
            raise OSError("device unplugged")
        if self.realtime:
            due = self._wall0 + (self._counter + self.block) / self.fs
            wait = due - time.monotonic()
            if wait > timeout_s:
                time.sleep(timeout_s)
                return SourceOutput()
            if wait > 0:
                time.sleep(wait)
        self._counter += self.skip.get(self._k, 0)
        first, n = self._counter, self.block
        t_first = first / self.fs
        host = time.time_ns()
        hits = [0.05 + k * self.hits_every_s for k in
                range(int((first + n) / self.fs / self.hits_every_s) + 2)]
        hammer = hammer_block(first, n, hits, self.peak_N, fs=self.fs)
        disp = first + np.arange(n, dtype=np.float64)
        if self._k == self.overload_block:
            disp[10:20] = 2e9
        out = SourceOutput()
        out.blocks.append(SourceBlock("hammer", first, hammer, host, t_first_s=t_first))
        out.blocks.append(SourceBlock("disp_x", first, disp, host, t_first_s=t_first))
        for name in self._extra:
            out.blocks.append(SourceBlock(name, first, disp.astype(np.float32), host,
                                          t_first_s=t_first))
        if self._k % 10 == 0 and self.with_series:
            t = np.array([t_first])
            out.series += [SeriesChunk("temp_front", t, np.array([20.0])),
                           SeriesChunk("temp_rear", t, np.array([20.2]))]
        self._counter += n
        self._k += 1
        return out


class SlowSource(BaseSource):
    """Like a CAN rig: thermocouples at 20 Hz in real time, and it accepts heater setpoints
    (the bearing follows with a 0.2 s time constant); it has no fast channel."""

    name = "fake-slow"
    paced = True

    def __init__(self):
        self.setpoint_C = 20.0
        self.temperature_C = 20.0
        self.setpoints: list[float] = []
        self._last = None

    def channels(self):
        return [c for c in channels() if c.kind == SERIES]

    def start(self, t0_ns):
        super().start(t0_ns)
        self._last = time.monotonic()

    def send_setpoint(self, *, temperature_C=None, speed_rpm=None):
        if temperature_C is None:
            return False  # no drive on this bus
        self.setpoint_C = temperature_C
        self.setpoints.append(temperature_C)
        return True

    def read(self, timeout_s=0.1):
        time.sleep(0.05)
        now = time.monotonic()
        dt, self._last = now - self._last, now
        self.temperature_C += (self.setpoint_C - self.temperature_C) * (1 - math.exp(-dt / 0.2))
        t = np.array([self.now_s()])
        return SourceOutput(series=[SeriesChunk("temp_front", t, np.array([self.temperature_C])),
                                    SeriesChunk("temp_rear", t, np.array([self.temperature_C]))])
