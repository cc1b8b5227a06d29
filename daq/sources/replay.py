"""The ``replay`` source: a recorded session played back as a source.

For tests and demonstrations: the recorder cannot tell it from a rig. Two ways to use it:

- **with a plan** (by default the plan the session was recorded with): each run the plan asks for
  is the session's next run, which must be of the same kind. Its signals, the slow channels and
  the source's events (``gap``, ``bus_error``, ``marker``; hits and overloads are found again by
  the recorder) are played at their **original session times**, so re-recording a session with
  its own plan gives the same runs, samples and times. The soak of a step plays the slow channels
  up to the end of the recorded soak. Ground truth, when the session has it, passes through.
- **free** (``rig acquire --duration``): the runs that hold samples are played back to back as
  one stream; each one's start is a ``marker`` event naming the original run, and from the second
  on the times are shifted to follow the previous one (the note says by how much).

``realtime=True`` plays at the original pace (wall clock), ``False`` as fast as possible.
"""
from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from daq.plan import Plan, plan_from_dict
from daq.sources.base import (
    SERIES,
    SIGNAL,
    BaseSource,
    ChannelInfo,
    RunRequest,
    SeriesChunk,
    SourceBlock,
    SourceEvent,
    SourceOutput,
)
from daq.store import open_session
from rigsim.errors import ConfigError, DriverError

_REPLAYED_EVENTS = ("gap", "bus_error", "marker")
_SOAK_STEP_S = 600.0  # session time played per read when a run has no samples (a soak)


class ReplaySource(BaseSource):
    """Plays the session file ``path`` back (see the module docstring)."""

    name = "replay"

    def __init__(self, path: str | Path, *, realtime: bool = False,
                 block_duration_s: float = 0.1):
        if not block_duration_s > 0:
            raise ConfigError(f"replay: block_duration_s = {block_duration_s} must be > 0")
        self.path = Path(path)
        self.paced = bool(realtime)
        self.block_duration_s = float(block_duration_s)
        self._session = open_session(self.path)  # BadFileError for anything but a session
        s = self._session
        self.bearing = str(s.attrs.get("bearing") or "B7007C")
        self.dbc_text = s.can_dbc
        self._runs = s.runs
        self._channels = self._collect_channels()
        self._series = {name: s.series_arrays(name) for name in s.series_names}
        self._session_events = s.events()
        self._frames = s.can_frames() if self.dbc_text is not None else None
        self._lock = threading.Lock()
        self._cursor = 0
        self._clock_s = 0.0
        self._counters = {c.name: 0 for c in self._channels if c.kind == SIGNAL}
        self._playing: Iterator[SourceOutput] | None = None
        self._finished = False
        self._truth_run: str | None = None
        self._wall0: float | None = None
        self._t_wall0 = 0.0
        self._series_played_to = -math.inf
        self._pace_to: float | None = None

    def _collect_channels(self) -> list[ChannelInfo]:
        signals: dict[str, tuple[ChannelInfo, str]] = {}
        for run in self._runs:
            for name, sig in run.signals.items():
                info = ChannelInfo(
                    name=name, role=sig.role, unit=sig.unit, kind=SIGNAL,
                    sample_rate_Hz=float(sig.sample_rate_Hz), location=sig.location,
                    direction=sig.direction, sensor=sig.sensor, source=f"replay of {self.path.name}",
                    sensitivity=float(sig.sensitivity), sensitivity_unit=sig.sensitivity_unit,
                    range_min=float(sig.range_min), range_max=float(sig.range_max),
                    dtype=_dtype_of(sig))
                if name in signals and signals[name][0].sample_rate_Hz != info.sample_rate_Hz:
                    raise ConfigError(f"replay: {self.path}: signal {name!r} has different sample "
                                      f"rates in {signals[name][1]} and {run.run_id}")
                signals.setdefault(name, (info, run.run_id))
        series = []
        for name in self._session.series_names:
            a = self._session.series_attrs(name)
            series.append(ChannelInfo(name=name, role=str(a.get("role", "")),
                                      unit=str(a.get("unit", "")), kind=SERIES,
                                      location=str(a.get("location", "")),
                                      sensor=str(a.get("sensor", "")),
                                      source=str(a.get("source", ""))))
        return [info for info, _ in signals.values()] + series

    # ---- the protocol ------------------------------------------------------------------------
    def channels(self) -> list[ChannelInfo]:
        return list(self._channels)

    def description(self) -> dict:
        rig = self._session.attrs.get("rig")
        rig = dict(rig) if isinstance(rig, dict) else {}
        rig["replayed_from"] = str(self.path)
        return rig

    def recorded_plan(self) -> Plan | None:
        """The plan the session was recorded with, or None when it was recorded freely."""
        plan = self._session.attrs.get("plan")
        if not isinstance(plan, dict) or not plan.get("steps"):
            return None
        return plan_from_dict(plan, source=f"{self.path} (plan attribute)")

    def recorded_duration_s(self) -> float:
        """Seconds of samples in the session's runs (what a free replay plays)."""
        total = 0.0
        for run in self._runs:
            lengths = [len(sig) / sig.sample_rate_Hz for sig in run.signals.values()]
            total += max(lengths, default=0.0)
        return total

    def start(self, t0_ns: int) -> None:
        super().start(t0_ns)
        if self._runs:
            self._clock_s = self._runs[0].t_start_s

    def stop(self) -> None:
        self._session.close()

    def now_s(self) -> float:
        return self._clock_s

    def send_setpoint(self, *, temperature_C=None, speed_rpm=None) -> bool:
        return True  # the recorded rig followed its setpoints; there is nothing to set

    def begin_run(self, request: RunRequest) -> bool:
        with self._lock:
            self._wall0 = None
            if request.kind == "soak" and request.record_signals:
                self._playing = self._play_free()
                return True
            if self._cursor >= len(self._runs):
                raise DriverError(f"replay: {self.path} has no run left for the {request.kind} run "
                                  f"of step {request.step}")
            run = self._runs[self._cursor]
            if run.kind != request.kind:
                raise DriverError(f"replay: the plan asks for a {request.kind} run (step "
                                  f"{request.step}) but {run.run_id} of {self.path} is a {run.kind} "
                                  "run; replay with the session's own plan")
            self._cursor += 1
            last = self._cursor == len(self._runs)
            self._truth_run = run.run_id
            self._playing = self._play_run(run, last)
            return True

    def end_run(self) -> None:
        with self._lock:
            self._playing = None

    def run_truth(self) -> dict | None:
        return self._session.truth(self._truth_run) if self._truth_run else None

    def read(self, timeout_s: float = 0.1) -> SourceOutput:
        with self._lock:
            playing = self._playing
            out = None
            self._pace_to = None
            if playing is not None:
                out = next(playing, None)
                if out is None:
                    self._playing = None
                    out = SourceOutput(run_complete=True)
            pace_to = self._pace_to
        if out is None:
            time.sleep(min(timeout_s, 0.01))
            return SourceOutput()
        if pace_to is not None:
            self._pace(pace_to)  # outside the lock: begin_run/end_run never wait for it
        return out

    # ---- playing -----------------------------------------------------------------------------
    def _play_run(self, run, last: bool) -> Iterator[SourceOutput]:
        """A run at its original times, with the slow channels since the previous run."""
        signals = {n: s for n, s in run.signals.items() if len(s)}
        t_end = run.t_end_s if math.isfinite(run.t_end_s) else max(
            [s.t_first_s + len(s) / s.sample_rate_Hz for s in signals.values()], default=run.t_start_s)
        t_end_series = math.inf if last else t_end
        run_events = run.events()
        step = self.block_duration_s if signals else (1.0 if self.paced else _SOAK_STEP_S)
        a = run.t_start_s
        while True:
            b = a + step
            out = SourceOutput()
            for name, sig in signals.items():
                block = self._block(name, sig, a, b, shift=0.0)
                if block is not None:
                    out.blocks.append(block)
            upper = min(b, t_end_series) if b < t_end else t_end_series
            self._add_series_and_events(out, run_events, self._series_played_to, upper, 0.0)
            self._series_played_to = upper
            self._pace_to = b
            self._clock_s = min(b, t_end) if math.isfinite(t_end) else b
            yield out
            if b >= t_end:
                return
            a = b

    def _play_free(self) -> Iterator[SourceOutput]:
        """Every remaining run with samples, back to back as one stream."""
        t_new = None
        for run in self._runs[self._cursor:]:
            signals = {n: s for n, s in run.signals.items() if len(s)}
            if not signals:
                continue
            t_first = min(s.t_first_s for s in signals.values())
            t_last = max(s.t_first_s + len(s) / s.sample_rate_Hz for s in signals.values())
            shift = 0.0 if t_new is None else t_new - t_first
            note = f"replay: {run.run_id} ({run.kind}, step {run.step})"
            if shift:
                note += f", times shifted by {shift:+.6g} s"
            first = SourceOutput(events=[SourceEvent(t_first + shift, "marker", value=run.step,
                                                     note=note)])
            yield first
            run_events = run.events()
            a = t_first
            while a < t_last:
                b = a + self.block_duration_s
                out = SourceOutput()
                for name, sig in signals.items():
                    block = self._block(name, sig, a, b, shift)
                    if block is not None:
                        out.blocks.append(block)
                self._add_series_and_events(out, run_events, a if a > t_first else a - 1e-12,
                                            min(b, t_last), shift, include_session=False)
                self._pace_to = b + shift
                self._clock_s = b + shift
                yield out
                a = b
            t_new = t_last + shift
            self._cursor = self._runs.index(run) + 1

    def _block(self, name: str, sig, a: float, b: float, shift: float) -> SourceBlock | None:
        fs = sig.sample_rate_Hz
        i0 = max(0, math.ceil((a - sig.t_first_s) * fs - 1e-9))
        i1 = min(len(sig), math.ceil((b - sig.t_first_s) * fs - 1e-9))
        if i1 <= i0:
            return None
        samples = sig[i0:i1]
        counter = self._counters[name]
        self._counters[name] += samples.size
        return SourceBlock(name, counter, samples, time.time_ns(),
                           t_first_s=sig.t_first_s + i0 / fs + shift)

    def _add_series_and_events(self, out: SourceOutput, run_events, a: float, b: float,
                               shift: float, include_session: bool = True) -> None:
        """Slow channels, events and CAN frames with times in (a, b]."""
        for name, (t, v) in self._series.items():
            lo, hi = np.searchsorted(t, [a, b], side="right")
            if hi > lo:
                out.series.append(SeriesChunk(name, t[lo:hi] + shift, v[lo:hi]))
        frames = [run_events]
        if include_session:
            frames.append(self._session_events)
        for events in frames:
            if len(events) == 0:
                continue
            chosen = events[(events.t_s > a) & (events.t_s <= b)
                            & events.kind.isin(_REPLAYED_EVENTS)]
            for row in chosen.itertuples():
                out.events.append(SourceEvent(float(row.t_s) + shift, str(row.kind),
                                              channel=str(row.channel), value=float(row.value),
                                              note=str(row.note)))
        if self._frames is not None and len(self._frames):
            t = self._frames["t_s"]
            lo, hi = np.searchsorted(t, [a, b], side="right")
            if hi > lo:
                frames_out = self._frames[lo:hi].copy()
                frames_out["t_s"] += shift
                out.can_frames = frames_out

    def _pace(self, t_s: float) -> None:
        """Original timing: wait until the wall clock has caught up with session time t_s."""
        if not self.paced:
            return
        if self._wall0 is None:
            self._wall0, self._t_wall0 = time.monotonic(), t_s - self.block_duration_s
        wait = self._wall0 + (t_s - self._t_wall0) - time.monotonic()
        if wait > 0:
            time.sleep(wait)


def _dtype_of(sig) -> str:
    sample = sig[0:1]
    return "float64" if np.asarray(sample).dtype == np.float64 else "float32"
