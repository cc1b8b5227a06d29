"""The ``sim`` source: the software rig (:class:`rigsim.rig.Rig`) in process.

The only module of ``daq`` that imports the simulator (DESIGN.md). The rig keeps simulated time:
a read produces the next piece of the requested run and advances the rig's clock over the same
span, so the slow channels (temperatures, speed, heater power) come with it. Nothing happens
between runs: simulated time stands still while the recorder is busy elsewhere, which makes a
session a pure function of the rig file, the seed and the plan.

- setpoints are always accepted (:meth:`SimSource.send_setpoint`): the heater controller and the
  drive are the rig's own. A speed change returns once the spindle has finished its ramp (in
  simulated time; the ramp's slow data come with the next read).
- a soak advances the rig in steps of ``soak_step_s`` and ends (``run_complete``) by the plan's
  soak condition, checked with :class:`daq.monitor.SoakTracker` on the same thermocouple readings
  the recorder stores.
- impact and vibration runs are :meth:`Rig.impact_run` and :meth:`Rig.vibration_run`, cut into
  blocks of ``block_duration_s``; their ground truth (SCHEMA 1.8) is :meth:`run_truth`.
- free recording (``--duration``): at speed a vibration run; at standstill an impact run with a
  hammer hit every ``free_hit_interval_s`` (the simulator has no idle mode).

``realtime=False`` (the default) runs as fast as the CPU allows and is not paced (the recorder
waits for room in its queue rather than drop). ``realtime=True`` paces every read to the wall
clock, like hardware, and is paced.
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
from rigsim.errors import ConfigError


class SimSource(BaseSource):
    """The software rig of ``rig_path`` (None: the default rig) with ``seed``."""

    name = "sim"

    def __init__(self, rig_path: str | None = None, *, seed: int = 0, realtime: bool = False,
                 block_duration_s: float = 0.1, soak_step_s: float = 30.0,
                 free_hit_interval_s: float = 2.0):
        from rigsim.rig import Rig

        for key, value in (("block_duration_s", block_duration_s), ("soak_step_s", soak_step_s),
                           ("free_hit_interval_s", free_hit_interval_s)):
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"sim source: {key} = {value!r} must be > 0")
        self.rig = Rig.from_file(rig_path, seed=seed)
        self.paced = bool(realtime)
        self.soak_step_s = float(soak_step_s)
        self.free_hit_interval_s = float(free_hit_interval_s)
        self._fast = self.rig.fast_channels
        self._slow = self.rig.slow_channels
        self.sample_rate_Hz = self._fast[0].sample_rate_Hz
        self.block_size = max(1, round(block_duration_s * self.sample_rate_Hz))
        description = self.rig.description
        self.bearing = str((description.get("rig") or {}).get("bearing") or "B7007C")
        self._description = description
        self._lock = threading.Lock()
        self._counters = {c.name: 0 for c in self._fast}
        self._bearing = BearingTemperature([c.name for c in self._slow
                                            if c.role == "bearing_temperature"])
        self._pending: list[SeriesChunk] = []  # slow data of a speed ramp, sent with the next read
        self._mode: str | None = None  # None, "soak", "run"
        self._soak: SoakTracker | None = None
        self._run = None
        self._blocks = None
        self._truth: dict | None = None
        self._speed_target_rpm = 0.0
        self._wall0: float | None = None
        self._sim0 = 0.0

    # ---- the protocol ------------------------------------------------------------------------
    def channels(self) -> list[ChannelInfo]:
        fast = [ChannelInfo(name=c.name, role=c.role, unit=c.unit, kind=SIGNAL,
                            sample_rate_Hz=c.sample_rate_Hz, location=c.location,
                            direction=c.direction, sensor=c.sensor, source="sim",
                            sensitivity=c.sensitivity, sensitivity_unit=c.sensitivity_unit,
                            range_min=c.range_min, range_max=c.range_max)
                for c in self._fast]
        slow = [ChannelInfo(name=c.name, role=c.role, unit=c.unit, kind=SERIES,
                            location=c.location, sensor=c.sensor, source="sim")
                for c in self._slow]
        return fast + slow

    def description(self) -> dict:
        return {**self._description, "source": "sim"}

    def now_s(self) -> float:
        return self.rig.time_s

    def send_setpoint(self, *, temperature_C=None, speed_rpm=None) -> bool:
        with self._lock:
            if temperature_C is not None:
                self.rig.set_setpoint(float(temperature_C))
            if speed_rpm is not None:
                self.rig.set_speed(float(speed_rpm))
                self._speed_target_rpm = float(speed_rpm)
                self._finish_ramp()  # the recorder waits for the drive, as an operator would
        return True

    def begin_run(self, request: RunRequest) -> bool:
        with self._lock:
            self._truth = None
            self._wall0 = None
            if request.kind == "soak" and not request.record_signals:
                band = None if math.isnan(request.settle_band_C) else request.settle_band_C
                timeout = None if math.isnan(request.timeout_s) else request.timeout_s
                soak = Soak(duration_s=request.duration_s, settle_band_C=band,
                            settle_time_s=request.settle_time_s, timeout_s=timeout)
                self._soak = SoakTracker(soak, request.setpoint_temperature_C, self.rig.time_s)
                self._mode = "soak"
                return True
            if request.kind == "impact":
                interval = None if math.isnan(request.hit_interval_s) else request.hit_interval_s
                self._run = self.rig.impact_run(request.n_hits, request.record_length_s,
                                                hit_interval_s=interval)
            elif request.kind == "vibration":
                self._run = self.rig.vibration_run(request.duration_s)
            else:  # free recording
                self._run = self._free_run(request.duration_s)
            self._blocks = self._run.blocks(self.block_size)
            self._mode = "run"
            return True

    def end_run(self) -> None:
        with self._lock:
            self._mode = None
            self._soak = None
            self._run = self._blocks = None

    def run_truth(self) -> dict | None:
        """The last run's truth, its numbers only (the store keeps numbers; lists such as the
        indices of simulated double hits are left out)."""
        if self._truth is None:
            return None
        return {key: float(value) for key, value in self._truth.items()
                if isinstance(value, (int, float, np.integer, np.floating))
                and not isinstance(value, bool)}

    def read(self, timeout_s: float = 0.1) -> SourceOutput:
        with self._lock:
            out = SourceOutput(series=self._pending)
            self._pending = []
            if self._mode == "soak":
                self._soak_step(out)
            elif self._mode == "run":
                self._run_step(out)
            sim_now = self.rig.time_s
        if out.is_empty():
            time.sleep(min(timeout_s, 0.005))
        elif self.paced:
            self._pace(sim_now)
        return out

    # ---- the pieces --------------------------------------------------------------------------
    def _finish_ramp(self) -> None:
        """Advance (simulated) until the spindle has reached its commanded speed."""
        for _ in range(3600):  # a second at a time: ramps take seconds, never an hour
            if self.rig.speed_rpm == self._speed_target_rpm:
                return
            self._pending += self._slow_chunks(self.rig.advance(1.0))
        raise ConfigError(f"sim source: the spindle did not reach {self._speed_target_rpm:g} rpm "
                          "within an hour of simulated time")

    def _free_run(self, duration_s: float):
        if self._speed_target_rpm > 0:
            return self.rig.vibration_run(duration_s)
        n_hits = max(1, int(duration_s // self.free_hit_interval_s))
        interval = duration_s / n_hits
        return self.rig.impact_run(n_hits, interval, hit_interval_s=interval)

    def _soak_step(self, out: SourceOutput) -> None:
        tracker = self._soak
        if tracker.done or tracker.timed_out:
            return
        chunks = self._slow_chunks(self.rig.advance(self.soak_step_s))
        out.series += chunks
        tracker.tick(self.rig.time_s)
        out.run_complete = tracker.done or tracker.timed_out

    def _run_step(self, out: SourceOutput) -> None:
        block = next(self._blocks, None)
        if block is None:
            self._truth = self._run.truth()
            self._mode = None
            out.run_complete = True
            return
        host = time.time_ns()
        n = 0
        for name, samples in block.data.items():
            n = len(samples)
            out.blocks.append(SourceBlock(name, self._counters[name], samples, host,
                                          t_first_s=block.t_first_s))
            self._counters[name] += n
        # the rig's clock follows the run, and the slow channels come with it
        t_end = block.t_first_s + n / self.sample_rate_Hz
        out.series += self._slow_chunks(self.rig.advance(max(t_end - self.rig.time_s, 0.0)))

    def _slow_chunks(self, slow: dict) -> list[SeriesChunk]:
        chunks = []
        for name, (t, v) in slow.items():
            if len(t):
                chunks.append(SeriesChunk(name, t, v))
                if self._soak is not None:
                    tb, Tb = self._bearing.update(name, t, v)
                    self._soak.update(tb, Tb)
                else:
                    self._bearing.update(name, t, v)
        return chunks

    def _pace(self, sim_now_s: float) -> None:
        if self._wall0 is None:
            self._wall0, self._sim0 = time.monotonic(), sim_now_s
            return
        wait = self._wall0 + (sim_now_s - self._sim0) - time.monotonic()
        if wait > 0:
            time.sleep(wait)
