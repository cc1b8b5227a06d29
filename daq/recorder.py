"""The recorder: sources -> bounded queues -> one writer thread -> the session file.

Threads and what they own:

- one **reader thread per source** calls ``source.read()`` in a loop and puts what it got into
  that source's bounded queue. A *paced* source (hardware, anything in real time) is never made
  to wait: when its queue is full the signal blocks are dropped and counted, and the writer
  records the loss as a ``gap`` event. A source that makes data on demand (``paced = False``:
  the simulator in simulated time, a fast replay) waits for room instead, since waiting loses
  nothing.
- the **writer thread** is the only one that touches the session file (``daq.store``). It checks
  sample counters (a jump is a ``gap`` event; the hole is filled with NaN so that sample ``n``
  stays at ``t_first_s + n / sample_rate_Hz``, and the block after it carries
  ``FLAG_GAP_BEFORE``), flags samples at or beyond a channel's range (``FLAG_CLIPPED`` and an
  ``overload`` event), triggers on the hammer force (``hit`` events with the peak force and a
  verdict), follows the bearing temperature for the soak, watches the free disk space and feeds
  the live view.
- the **main thread** runs the plan: setpoints (sent to the rig, or asked of the operator), soaks,
  runs. It talks to the writer through commands that are ordered with the data by a sequence
  number, so a run begins and ends exactly between the blocks it should.

The session ends with exit status ``success``, ``abort`` (:meth:`Recorder.stop`, which the CLI
calls on SIGINT/SIGTERM) or ``fail`` with the reason (a source or store error, a soak that timed
out with ``on_timeout = "fail"``, the disk nearly full).
"""
from __future__ import annotations

import itertools
import math
import queue
import shutil
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from daq.monitor import BearingTemperature, Hit, HitDetector, SoakTracker, clipped_mask
from daq.plan import ImpactRun, Plan, RunSpec, Soak, Step, VibrationRun
from daq.sources.base import (
    FLAG_CLIPPED,
    FLAG_GAP_BEFORE,
    FLAG_OVERFLOW,
    SERIES,
    SIGNAL,
    ChannelInfo,
    RunRequest,
    Source,
    SourceEvent,
    SourceOutput,
    call_optional,
)
from daq.store import DiskFullError, SeriesSpec, SessionWriter, SignalSpec
from rigsim.errors import ConfigError, RigError

DEFAULT_TRIGGER_LEVEL_N = 20.0
DEFAULT_RECORD_LENGTH_S = 0.5
_FILL_CHUNK = 1 << 22  # NaN filler is written in pieces of this many samples at most
_HOLD_BLOCKS = 64  # blocks kept while waiting for every signal of a new run to start
_BATCH_READS = 8  # queued reads the writer takes together
_BATCH_SAMPLES = 1 << 23  # samples of one signal merged into one block at most


@dataclass
class LiveStatus:
    """What the live view shows; handed to the ``live`` callback (from the writer thread)."""

    t_s: float
    step: int
    setpoint_C: float
    run_id: str | None
    run_kind: str | None
    levels: dict[str, tuple[float, float]]  # channel -> (RMS, peak |x|) of its last block, in unit
    units: dict[str, str]
    temperatures_C: dict[str, float]  # the latest value of every series, in its unit
    bearing_temperature_C: float
    hits: list[Hit]  # of the current run
    new_hits: list[Hit]  # hits whose verdict became final since the last call
    soak: str
    n_gaps: int
    samples_lost: int
    queue_depth: int


@dataclass
class RecordingSummary:
    path: Path
    exit_status: str
    reason: str
    run_ids: list[str] = field(default_factory=list)
    samples_written: int = 0
    samples_lost: int = 0
    n_gaps: int = 0
    n_hits: int = 0
    max_queue_depth: int = 0
    queue_items: int = 0
    wall_time_s: float = 0.0


class _Stopped(Exception):
    """The session is ending (stop requested, a failure, the disk nearly full)."""


@dataclass
class _Item:
    seq: int
    reader: int
    output: SourceOutput
    drops: list[tuple[str, int, int]] = field(default_factory=list)  # (channel, first, n)


@dataclass
class _Command:
    seq: int
    fn: Callable[[], object]
    always: bool = False  # runs even after the writer failed (the final close)
    future: Future = field(default_factory=Future)


@dataclass
class _Channel:
    """The writer's state of one signal channel across the session."""

    info: ChannelInfo
    last_block: np.ndarray | None = None  # for the live view's levels
    in_overload: bool = False


class _OpenRun:
    """The writer's state of the run being recorded."""

    def __init__(self, request: RunRequest, signals: list[ChannelInfo], t_start_s: float,
                 preload_N: float, label: str):
        self.request = request
        self.signals = {c.name: c for c in signals}
        self.t_start_s = t_start_s
        self.preload_N = preload_N
        self.label = label
        self.writer = None  # daq.store.RunWriter, made once every signal has started
        self.run_id: str | None = None
        self.first_counter: dict[str, int] = {}
        self.t_first_s: dict[str, float] = {}
        self.expected: dict[str, int] = {}
        self.written: dict[str, int] = {}  # samples in the file, NaN filler included
        self.held: list[tuple[_Item, list]] = []  # blocks waiting for the run to be created
        self.held_events: list[SourceEvent] = []
        self.t_end_s = t_start_s
        self.complete = False
        self.hits: HitDetector | None = None
        self.hammer: str | None = None  # the hammer_force signal the hits are found on
        self.drops: dict[str, list[tuple[int, int]]] = {}  # signal -> (first counter, n) dropped


class Recorder:
    """Records a session from one or more sources into ``path``.

    Parameters
    ----------
    sources : the sources, constructed but not started. Channel names must be unique.
    path : the session file to write; an existing file is refused unless ``overwrite``.
    queue_items : bound of each source's queue, in reads.
    min_free_bytes : the free-space guard: below this on the file's disk, the session stops
        cleanly with ``fail`` ("disk nearly full: ..."), checked every ``disk_check_interval_s``.
    live : ``live(LiveStatus)``, called from the writer thread about every ``live_interval_s``
        and at once when a hit's verdict is known.
    prompt : ``prompt(message, wait)`` for the operator: ``wait=True`` returns once the operator
        has done it (the CLI waits for Enter), ``wait=False`` only tells.
    progress : ``progress(fraction_done, message)``.
    writer_hook : test hook, called by the writer thread before each read's data is written.
    """

    def __init__(self, sources: Sequence[Source], path: str | Path, *, overwrite: bool = False,
                 queue_items: int = 64, min_free_bytes: float = 100e6,
                 disk_check_interval_s: float = 1.0,
                 live: Callable[[LiveStatus], None] | None = None, live_interval_s: float = 0.25,
                 prompt: Callable[[str, bool], None] | None = None,
                 progress: Callable[[float, str], None] | None = None,
                 writer_hook: Callable[[], None] | None = None,
                 rig_description: dict | None = None, bearing: str | None = None):
        if not sources:
            raise ConfigError("the recorder needs at least one source")
        self.sources = list(sources)
        self.path = Path(path)
        self.overwrite = overwrite
        self.queue_items = int(queue_items)
        self.min_free_bytes = float(min_free_bytes)
        self.disk_check_interval_s = float(disk_check_interval_s)
        self._live = live
        self._live_interval_s = float(live_interval_s)
        self._prompt = prompt
        self._progress = progress
        self._writer_hook = writer_hook
        self._channels: dict[str, ChannelInfo] = {}
        for source in self.sources:
            for channel in source.channels():
                if channel.name in self._channels:
                    raise ConfigError(f"channel {channel.name!r} is offered by two sources")
                if channel.kind not in (SIGNAL, SERIES):
                    raise ConfigError(f"channel {channel.name!r}: kind {channel.kind!r} is neither "
                                      f"{SIGNAL!r} nor {SERIES!r}")
                self._channels[channel.name] = channel
        self._signal_names = [n for n, c in self._channels.items() if c.kind == SIGNAL]
        self._rig_description = rig_description
        self._bearing = bearing
        # shared state, guarded by _cond
        self._cond = threading.Condition()
        self._stop_event = threading.Event()
        self._stop_status: tuple[str, str] | None = None
        self._seq = itertools.count()
        self._wake = threading.Event()
        self._commands: deque[_Command] = deque()  # at most one: the main thread waits for it
        self._queues: list[queue.Queue[_Item]] = []
        self._inflight: list[int | None] = []
        self._readers_stop = threading.Event()
        self._summary = RecordingSummary(self.path, "success", "")
        self.closing = False  # True once the session is being closed (signals are ignored then)
        self._used = False

    # ---- the public surface --------------------------------------------------------------
    def stop(self, exit_status: str = "abort", reason: str = "stopped by the operator") -> None:
        """End the session as soon as possible (safe from any thread or a signal handler)."""
        with self._cond:
            if self._stop_status is None:
                self._stop_status = (exit_status, reason)
            self._cond.notify_all()
        self._stop_event.set()

    def record_plan(self, plan: Plan) -> RecordingSummary:
        """Run the whole campaign: per step the setpoint, the soak, then the step's runs."""
        self._check_plan(plan)
        with self._session(plan.to_dict(), n_units=len(plan.steps) + plan.n_runs()):
            for step in plan.steps:
                self._set_speed(0.0)  # the rig soaks at standstill
                self._set_temperature(step.setpoint_C)
                self._soak(step, plan)
                for run in step.runs:
                    self._set_speed(run.speed_rpm)
                    self._record_run(step, run, plan)
            self._set_speed(0.0)
        return self._summary

    def record_free(self, duration_s: float) -> RecordingSummary:
        """Record every channel for ``duration_s`` as one ``soak`` run, with no plan."""
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ConfigError(f"--duration must be a positive number of seconds, got {duration_s}")
        with self._session({}, n_units=1):
            request = RunRequest(kind="soak", duration_s=float(duration_s), record_signals=True)
            self._run_and_wait(request, self._signal_names, math.nan, "free recording",
                               lambda run: self._elapsed(run) >= duration_s,
                               lambda run: min(self._elapsed(run) / duration_s, 1.0))
        return self._summary

    def _check_plan(self, plan: Plan) -> None:
        roles = {c.role for c in self._channels.values() if c.kind == SIGNAL}
        kinds = {run.kind for step in plan.steps for run in step.runs}
        settles = any(step.soak.settle_band_C is not None for step in plan.steps)
        if settles and not any(c.role == "bearing_temperature" for c in self._channels.values()):
            raise ConfigError(f"{plan.source}: the soaks wait for the bearing temperature to "
                              "settle but no source has a bearing_temperature channel")
        if "impact" in kinds and "hammer_force" not in roles:
            raise ConfigError(f"{plan.source}: the plan has impact runs but the source has no "
                              "hammer_force channel")
        if kinds and not roles:
            raise ConfigError(f"{plan.source}: the plan has {' and '.join(sorted(kinds))} runs "
                              "but the source has no fast (signal) channel; record it with "
                              "--duration, or add a DAQ source")

    # ---- session lifecycle (main thread) ---------------------------------------------------
    def _session(self, plan_dict: dict, n_units: int):
        return _SessionContext(self, plan_dict, n_units)

    def check_ready(self) -> None:
        """Refuse at once what would stop the session at its start: an existing output file
        (without ``overwrite``), a missing directory, a disk below the free-space margin."""
        if self.path.exists() and not self.overwrite:
            raise ConfigError(f"{self.path}: exists already; refusing to overwrite it "
                              "(give --overwrite)")
        if not self.path.parent.is_dir():
            raise ConfigError(f"{self.path.parent}: no such directory for the output file")
        self._check_disk()

    def _open(self, plan_dict: dict) -> None:
        if self._used:
            raise ConfigError("a Recorder records one session: make a new one for the next")
        self._used = True
        self.check_ready()
        series = [SeriesSpec(name=c.name, role=c.role, unit=c.unit, location=c.location,
                             sensor=c.sensor, source=c.source)
                  for c in self._channels.values() if c.kind == SERIES]
        dbc = next((s.dbc_text for s in self.sources if getattr(s, "dbc_text", None)), None)
        description = self._rig_description or self._describe()
        bearing = self._bearing or str(description.get("bearing") or
                                       getattr(self.sources[0], "bearing", "B7007C"))
        t0_ns = time.time_ns()
        started = []
        try:
            for source in self.sources:
                source.start(t0_ns)
                started.append(source)
            self._writer = SessionWriter.create(self.path, rig=description, plan=plan_dict,
                                                bearing=bearing, series=series, can_dbc=dbc,
                                                t0_ns=t0_ns, overwrite=self.overwrite)
        except BaseException:
            for source in started:
                _quietly(source.stop)
            raise
        self._t0_ns = t0_ns
        self._wall_start = time.monotonic()
        self._init_writer_state()
        self._queues = [queue.Queue(maxsize=self.queue_items) for _ in self.sources]
        self._inflight = [None] * len(self.sources)
        self._writer_thread = threading.Thread(target=self._writer_main, name="rig-writer",
                                               daemon=True)
        self._readers = [threading.Thread(target=self._reader_main, args=(index, source),
                                          name=f"rig-reader-{index}", daemon=True)
                         for index, source in enumerate(self.sources)]
        self._writer_thread.start()
        for thread in self._readers:
            thread.start()

    def _describe(self) -> dict:
        descriptions = [call_optional(s, "description") for s in self.sources]
        if len(descriptions) == 1:
            return descriptions[0]
        return {"sources": descriptions}

    def _close(self, exit_status: str, reason: str) -> None:
        """Stop the sources and readers, write what is queued, end the run, close the file."""
        self.closing = True
        for source in self.sources:
            _quietly(lambda s=source: call_optional(s, "end_run"))
        self._readers_stop.set()
        for thread in self._readers:
            thread.join(timeout=10.0)
        for source in self.sources:
            _quietly(source.stop)
        command = _Command(next(self._seq), lambda: self._w_close(exit_status, reason),
                           always=True)
        self._commands.append(command)
        self._wake.set()
        self._writer_thread.join(timeout=120.0)
        final_status, final_reason = self._writer_final
        self._summary.exit_status = final_status
        self._summary.reason = final_reason
        self._summary.wall_time_s = time.monotonic() - self._wall_start
        self._summary.queue_items = self.queue_items

    # ---- the plan (main thread) ----------------------------------------------------------
    def _set_temperature(self, setpoint_C: float) -> None:
        self._setpoint_C = setpoint_C
        self._call(lambda: self._w_session_event("setpoint", value=setpoint_C,
                                                 note="heater setpoint, degC"))
        accepted = [call_optional(s, "send_setpoint", temperature_C=setpoint_C)
                    for s in self.sources]
        if not any(accepted):
            self._ask(f"set the heater to {setpoint_C:g} C and press Enter", wait=True)

    def _set_speed(self, speed_rpm: float) -> None:
        if self._speed_rpm is not None and self._speed_rpm == speed_rpm:
            return
        self._speed_rpm = speed_rpm
        self._call(lambda: self._w_session_event("setpoint", value=speed_rpm,
                                                 note="spindle speed setpoint, rpm"))
        accepted = [call_optional(s, "send_setpoint", speed_rpm=speed_rpm) for s in self.sources]
        if not any(accepted):
            text = ("stop the spindle" if speed_rpm == 0 else f"run the spindle at {speed_rpm:g} rpm")
            self._ask(f"{text} and press Enter", wait=True)

    def _soak(self, step: Step, plan: Plan) -> None:
        soak = step.soak
        request = RunRequest(kind="soak", step=step.index, setpoint_temperature_C=step.setpoint_C,
                             speed_rpm=self._speed_rpm or 0.0, duration_s=soak.duration_s,
                             record_signals=False,
                             settle_band_C=(math.nan if soak.settle_band_C is None
                                            else soak.settle_band_C),
                             settle_time_s=soak.settle_time_s,
                             timeout_s=math.nan if soak.timeout_s is None else soak.timeout_s)
        where = f"step {step.index} ({step.setpoint_C:g} C)"
        self._call(lambda: self._w_start_soak(soak, step.setpoint_C))
        self._run_and_wait(request, [], plan.preload_N, f"{where}: soak",
                           lambda run: self._soak_tracker.done or self._soak_tracker.timed_out,
                           lambda run: self._soak_tracker.fraction(),
                           status=lambda: self._soak_tracker.status())
        tracker = self._soak_tracker
        if not tracker.done:
            note = tracker.timeout_note()
            self._call(lambda: self._w_session_event("marker", value=tracker.temperature_C,
                                                     note=note))
            if soak.on_timeout == "fail":
                self.stop("fail", f"{where}: {note}")
                raise _Stopped()

    def _record_run(self, step: Step, run: RunSpec, plan: Plan) -> None:
        where = f"step {step.index} ({step.setpoint_C:g} C): {run.kind} at {run.speed_rpm:g} rpm"
        if isinstance(run, ImpactRun):
            request = RunRequest(kind="impact", step=step.index,
                                 setpoint_temperature_C=step.setpoint_C, speed_rpm=run.speed_rpm,
                                 n_hits=run.n_hits, record_length_s=run.record_length_s,
                                 hit_interval_s=(math.nan if run.hit_interval_s is None
                                                 else run.hit_interval_s),
                                 trigger_level_N=run.trigger_level_N,
                                 pretrigger_s=run.pretrigger_s)

            def hits_done(state: _OpenRun) -> bool:
                return (state.hits is not None and state.hits.n_good >= run.n_hits
                        and state.hits.all_windows_closed())

            def hits_fraction(state: _OpenRun) -> float:
                return 0.0 if state.hits is None else min(state.hits.n_good / run.n_hits, 1.0)

            def hits_status() -> str:
                state = self._run
                n = 0 if state is None or state.hits is None else state.hits.n_good
                return f"{n}/{run.n_hits} good hits"

            self._run_and_wait(request, self._signal_names, plan.preload_N, where, hits_done,
                               hits_fraction, status=hits_status, label=run.label,
                               operator=f"strike the hammer: {run.n_hits} hits")
        else:
            assert isinstance(run, VibrationRun)
            request = RunRequest(kind="vibration", step=step.index,
                                 setpoint_temperature_C=step.setpoint_C, speed_rpm=run.speed_rpm,
                                 duration_s=run.duration_s)
            self._run_and_wait(request, self._signal_names, plan.preload_N, where,
                               lambda state: self._recorded_s(state) >= run.duration_s,
                               lambda state: min(self._recorded_s(state) / run.duration_s, 1.0),
                               label=run.label)

    def _run_and_wait(self, request: RunRequest, signals: list[str], preload_N: float | None,
                      where: str, done: Callable[[_OpenRun], bool],
                      fraction: Callable[[_OpenRun], float], *,
                      status: Callable[[], str] | None = None, label: str = "",
                      operator: str | None = None) -> None:
        """Open a run, have the sources produce it (or capture it), wait until it is over."""
        t_start = max(call_optional(s, "now_s") for s in self.sources)
        infos = [self._channels[name] for name in signals] or \
            [self._channels[name] for name in self._signal_names]
        preload = math.nan if preload_N is None else preload_N
        self._call(lambda: self._w_begin_run(request, infos, t_start, preload, label))
        produced = [bool(call_optional(s, "begin_run", request)) for s in self.sources]
        if operator and not any(produced):
            self._ask(operator, wait=False)

        def over(state: _OpenRun) -> bool:
            if any(produced):
                return state.complete
            return done(state)

        try:
            self._wait_run(over, fraction, where, status)
        finally:
            for source, made in zip(self.sources, produced):
                if made:
                    call_optional(source, "end_run")
        self._call(lambda: self._w_end_run("success", ""))
        truth = [call_optional(s, "run_truth") for s in self.sources]
        truth = next((t for t in truth if t), None)
        run_id = self._last_run_id
        if truth and run_id:
            self._call(lambda: self._writer.write_truth(run_id, truth))
        self._units_done += 1

    def _wait_run(self, over, fraction, where, status) -> None:
        last_progress = 0.0
        with self._cond:
            while True:
                self._raise_if_stopped()
                state = self._run
                if state is not None and over(state):
                    return
                self._cond.wait(0.1)
                now = time.monotonic()
                if self._progress is not None and now - last_progress > 0.2 and state is not None:
                    last_progress = now
                    message = where + (": " + status() if status else "")
                    share = fraction(state)
                    self._cond.release()
                    try:
                        self._progress((self._units_done + share) / self._n_units, message)
                    finally:
                        self._cond.acquire()

    def _recorded_s(self, state: _OpenRun) -> float:
        """Seconds of data recorded in the run: the shortest signal that has started."""
        if not state.written:
            return 0.0
        return min(n / state.signals[name].sample_rate_Hz for name, n in state.written.items())

    def _elapsed(self, state: _OpenRun) -> float:
        if state.request.record_signals and self._signal_names:
            return self._recorded_s(state)
        return self._data_clock_s - state.t_start_s

    def _ask(self, message: str, *, wait: bool) -> None:
        if self._prompt is None:
            if wait:
                raise ConfigError(f"the rig did not accept a setpoint and nobody can be asked "
                                  f"to: {message}")
            return
        self._prompt(message, wait)

    def _call(self, fn: Callable[[], object]) -> object:
        """Run ``fn`` on the writer thread, ordered after every block read before now."""
        command = _Command(next(self._seq), fn)
        self._commands.append(command)
        self._wake.set()
        while True:
            try:
                return command.future.result(timeout=0.1)
            except FutureTimeout:
                if not self._writer_thread.is_alive():
                    raise _Stopped() from None
                with self._cond:
                    self._raise_if_stopped()

    def _raise_if_stopped(self) -> None:
        if self._stop_event.is_set():
            raise _Stopped()

    # ---- reader threads ------------------------------------------------------------------
    def _reader_main(self, index: int, source: Source) -> None:
        q = self._queues[index]
        paced = bool(getattr(source, "paced", True))
        pending: list[_Item] = []  # what a full queue could not take (signal blocks dropped)
        name = getattr(source, "name", type(source).__name__)
        while not self._readers_stop.is_set():
            seq = next(self._seq)
            # what this reader still holds is as old as its oldest read: commands wait for it
            self._inflight[index] = pending[0].seq if pending else seq
            try:
                output = source.read(timeout_s=0.05)
            except RigError as exc:
                self._inflight[index] = None
                self.stop("fail", f"source {name}: {exc}")
                return
            except Exception as exc:  # noqa: BLE001 -- a driver's own error fails the session
                self._inflight[index] = None
                self.stop("fail", f"source {name}: {type(exc).__name__}: {exc}")
                return
            item = _Item(seq, index, output)
            if pending:
                item = _merge(pending + [item])
                pending = []
            if item.output.is_empty() and not item.drops:
                self._inflight[index] = None
                continue
            if paced:
                try:
                    q.put_nowait(item)
                except queue.Full:
                    pending = [_without_blocks(item)]
            else:
                while not self._readers_stop.is_set():
                    try:
                        q.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                else:
                    pending = [item]
            self._note_depth(q.qsize())
            self._inflight[index] = pending[0].seq if pending else None
            self._wake.set()
        if pending:  # the end: there is time to wait for room now
            self._inflight[index] = pending[0].seq
            try:
                q.put(_merge(pending), timeout=30.0)
            except queue.Full:
                pass
            self._inflight[index] = None
            self._wake.set()

    def _note_depth(self, depth: int) -> None:
        self._summary.max_queue_depth = max(self._summary.max_queue_depth, depth)

    # ---- the writer thread ---------------------------------------------------------------
    def _init_writer_state(self) -> None:
        self._run: _OpenRun | None = None
        self._last_run_id: str | None = None
        self._units_done = 0
        self._n_units = 1
        self._speed_rpm: float | None = None
        self._setpoint_C = math.nan
        self._data_clock_s = 0.0
        self._signal_state = {n: _Channel(c) for n, c in self._channels.items()
                              if c.kind == SIGNAL}
        self._series_latest: dict[str, float] = {}
        self._series_last_t: dict[str, float] = {}
        self._bearing = BearingTemperature([n for n, c in self._channels.items()
                                            if c.role == "bearing_temperature"])
        self._soak_tracker: SoakTracker | None = None
        self._writer_failed: str | None = None
        self._writer_final = ("fail", "the writer did not finish")
        self._next_disk_check = 0.0
        self._next_live = 0.0
        self._new_hits: list[Hit] = []
        self._wake_main = False

    def _writer_main(self) -> None:
        heads: list[_Item | None] = [None] * len(self.sources)
        while True:
            self._wake.clear()
            for i, q in enumerate(self._queues):
                if heads[i] is None:
                    try:
                        heads[i] = q.get_nowait()
                    except queue.Empty:
                        pass
            data = min((h for h in heads if h is not None), key=lambda h: h.seq, default=None)
            command = self._commands[0] if self._commands else None
            if command is not None and (data is None or command.seq < data.seq) \
                    and self._nothing_in_flight_before(command.seq):
                self._commands.popleft()
                self._run_command(command)
                if self._writer_final_set:
                    return
                continue
            if data is not None:
                heads[data.reader] = None
                item = self._batch(data, heads, command)
                self._guarded(lambda item=item: self._w_item(item))
                self._housekeeping()
                continue
            self._housekeeping()
            self._wake.wait(0.05)

    _writer_final_set = False

    def _batch(self, first: _Item, heads: list, command: _Command | None) -> _Item:
        """``first`` and the reads queued behind it (up to the next command): written together,
        a signal's consecutive blocks become one block, and the file is flushed once for all."""
        batch = [first]
        q = self._queues[first.reader]
        while len(batch) < _BATCH_READS:
            try:
                item = q.get_nowait()
            except queue.Empty:
                break
            if command is not None and item.seq > command.seq:
                heads[first.reader] = item
                break
            batch.append(item)
        return batch[0] if len(batch) == 1 else _merge(batch)

    def _nothing_in_flight_before(self, seq: int) -> bool:
        return all(s is None or s > seq for s in self._inflight)

    def _run_command(self, command: _Command) -> None:
        if self._writer_failed is not None and not command.always:
            command.future.set_exception(_Stopped())
            return
        try:
            command.future.set_result(command.fn())
        except BaseException as exc:  # noqa: BLE001 -- handed to the waiting thread
            if not command.future.done():
                command.future.set_exception(exc)
            self._writer_error(exc)

    def _guarded(self, fn: Callable[[], None]) -> None:
        if self._writer_failed is not None:
            return  # after a failure the data is drained and dropped: nothing more is written
        try:
            fn()
        except BaseException as exc:  # noqa: BLE001 -- the session fails with the reason
            self._writer_error(exc)
        if self._wake_main:  # only what ends a wait; the main thread polls the rest 10 times/s
            self._wake_main = False
            with self._cond:
                self._cond.notify_all()

    def _writer_error(self, exc: BaseException) -> None:
        reason = str(exc) if isinstance(exc, RigError) else f"{type(exc).__name__}: {exc}"
        if self._writer_failed is None:
            self._writer_failed = reason
        self.stop("fail", reason)

    def _housekeeping(self) -> None:
        tracker = self._soak_tracker
        if tracker is not None and self._run is not None and self._run.request.kind == "soak":
            # time passes even when no reading arrives: a time-only soak and a timeout end
            tracker.tick(max(call_optional(s, "now_s") for s in self.sources))
            if tracker.done or tracker.timed_out:
                self._wake_main = True
                with self._cond:
                    self._cond.notify_all()
        now = time.monotonic()
        if now >= self._next_disk_check:
            self._next_disk_check = now + self.disk_check_interval_s
            try:
                self._check_disk()
            except RigError as exc:
                self.stop("fail", str(exc))
        if self._live is not None and (now >= self._next_live or self._new_hits):
            self._next_live = now + self._live_interval_s
            self._call_live()

    def _check_disk(self) -> None:
        directory = self.path.parent if self.path.parent.is_dir() else Path(".")
        free = shutil.disk_usage(directory).free
        if free < self.min_free_bytes:
            raise DiskFullError(f"disk nearly full: {free / 1e6:.0f} MB free on "
                                f"{directory.resolve()} (the recorder stops below "
                                f"{self.min_free_bytes / 1e6:.0f} MB)")

    # ---- writer: commands ----------------------------------------------------------------
    def _w_session_event(self, kind: str, *, value: float = math.nan, channel: str = "",
                         note: str = "") -> None:
        t = max(call_optional(s, "now_s") for s in self.sources)
        self._writer.append_event(max(t, self._data_clock_s), kind, channel=channel,
                                  value=value, note=note)

    def _w_start_soak(self, soak: Soak, setpoint_C: float) -> None:
        t_start = max(max(call_optional(s, "now_s") for s in self.sources), self._data_clock_s)
        self._soak_tracker = SoakTracker(soak, setpoint_C, t_start)

    def _w_begin_run(self, request: RunRequest, signals: list[ChannelInfo], t_start_s: float,
                     preload_N: float, label: str) -> None:
        state = _OpenRun(request, signals, t_start_s, preload_N, label)
        for channel in self._signal_state.values():  # an overload episode ends with its run
            channel.in_overload = False
        hammer = [c for c in signals if c.role == "hammer_force"]
        if hammer:
            level = request.trigger_level_N
            length = request.record_length_s
            state.hits = HitDetector(
                DEFAULT_TRIGGER_LEVEL_N if math.isnan(level) else level,
                hammer[0].sample_rate_Hz,
                record_length_s=DEFAULT_RECORD_LENGTH_S if math.isnan(length) else length,
                range_max_N=hammer[0].range_max)
            state.hammer = hammer[0].name
        self._run = state
        if not request.record_signals or not signals:
            # a soak only logs the slow channels: its signals are declared and stay empty (and
            # with no signal channel at all there is nothing to wait for)
            self._create_run(state)

    def _w_end_run(self, exit_status: str, reason: str) -> None:
        state = self._run
        if state is None:
            return
        if state.writer is None:
            self._create_run(state)
        if state.hits is not None:
            state.hits.flush()
            self._emit_final_hits(state)
        for name, drops in state.drops.items():  # lost after the last block that arrived
            lost = sum(n for first, n in drops if first >= state.expected.get(name, 0))
            if lost:
                self._gap_event(state, name, state.t_end_s, lost,
                                "lost at the end of the run: recorder queue full")
        t_end = state.t_end_s  # the end of the last sample written
        if not state.request.record_signals or not any(state.written.values()):
            t_end = max(t_end, self._data_clock_s)  # a run of slow channels only
        state.writer.end(t_end_s=t_end, exit_status=exit_status, reason=reason)
        self._last_run_id = state.run_id
        if state.run_id is not None:
            self._summary.run_ids.append(state.run_id)
        self._run = None

    def _w_close(self, exit_status: str, reason: str) -> None:
        # the readers have stopped: write every queued read first
        for q in self._queues:
            while True:
                try:
                    item = q.get_nowait()
                except queue.Empty:
                    break
                self._guarded(lambda item=item: self._w_item(item))
        if self._writer_failed is not None:
            exit_status, reason = "fail", self._writer_failed
        try:
            if self._run is not None and self._writer_failed is None:
                self._w_end_run(exit_status, reason or "session ended during the run")
        except BaseException as exc:  # noqa: BLE001
            self._writer_error(exc)
            exit_status, reason = "fail", self._writer_failed or reason
        try:
            self._writer.close(exit_status, reason)
        except DiskFullError as exc:
            exit_status, reason = "fail", str(exc)
        except RigError as exc:
            exit_status, reason = "fail", reason or str(exc)
        self._writer_final = (exit_status, reason)
        self._writer_final_set = True

    # ---- writer: data --------------------------------------------------------------------
    def _w_item(self, item: _Item) -> None:
        if self._writer_hook is not None:
            self._writer_hook()
        out = item.output
        state = self._run
        for channel, first, n in item.drops:
            self._summary.samples_lost += n
            if state is not None and channel in state.signals:
                state.drops.setdefault(channel, []).append((first, n))
            elif channel in self._channels and self._channels[channel].kind == SERIES:
                self._writer.append_event(self._data_clock_s, "gap", channel=channel, value=n,
                                          note="series readings lost: recorder queue full")
        if out.can_frames is not None and len(out.can_frames):
            self._writer.append_can_frames(out.can_frames)
        for chunk in out.series:
            self._w_series(chunk.channel, chunk.t_s, chunk.value)
        if out.blocks:
            self._w_blocks(item, out.blocks)
        for event in out.events:
            self._w_source_event(event)
        if out.run_complete and state is not None:
            if state.writer is None and state.held:
                self._create_run(state)
            state.complete = True
            self._wake_main = True
        if state is not None and state.hits is not None and state.writer is not None:
            self._emit_final_hits(state)

    def _w_series(self, name: str, t_s: np.ndarray, value: np.ndarray) -> None:
        t = np.asarray(t_s, dtype=np.float64)
        v = np.asarray(value, dtype=np.float64)
        if t.size == 0:
            return
        # /series times never go back: readings out of order (a source's clock that jumped)
        # are left out and said so, instead of failing the session
        last = self._series_last_t.get(name, -math.inf)
        running_max = np.maximum.accumulate(np.concatenate(([last], t)))[:-1]
        keep = np.isfinite(t) & (t >= running_max)
        if not keep.all():
            bad = int((~keep).sum())
            self._writer.append_event(self._data_clock_s, "marker", channel=name, value=bad,
                                      note=f"{bad} readings out of time order left out")
            t, v = t[keep], v[keep]
            if t.size == 0:
                return
        self._writer.append_series(name, t, v)
        self._series_last_t[name] = float(t[-1])
        self._series_latest[name] = float(v[-1])
        self._data_clock_s = max(self._data_clock_s, float(t[-1]))
        tb, Tb = self._bearing.update(name, t, v)
        state = self._run
        if self._soak_tracker is not None and state is not None and state.request.kind == "soak":
            if tb.size:
                self._soak_tracker.update(tb, Tb)
            self._soak_tracker.tick(self._data_clock_s)
            if self._soak_tracker.done or self._soak_tracker.timed_out:
                self._wake_main = True

    def _w_source_event(self, event: SourceEvent) -> None:
        state = self._run
        if state is not None and state.writer is not None:
            state.writer.append_event(event.t_s, event.kind, channel=event.channel,
                                      value=event.value, note=event.note)
        elif state is not None:
            state.held_events.append(event)
        else:
            self._writer.append_event(event.t_s, event.kind, channel=event.channel,
                                      value=event.value, note=event.note)
        if event.kind == "gap":
            self._summary.n_gaps += 1

    def _w_blocks(self, item: _Item, blocks: list) -> None:
        state = self._run
        in_run = []
        for block in blocks:
            channel = self._signal_state.get(block.channel)
            if channel is None:
                raise RigError(f"source sent a block of {block.channel!r}, which it did not "
                               "declare as a signal channel")
            channel.last_block = block.samples
            n = len(block.samples)
            t_first = block.t_first_s
            if math.isnan(t_first):  # the block arrived when its last sample was taken
                t_first = (block.host_time_ns - self._t0_ns) / 1e9 - n / channel.info.sample_rate_Hz
                block.t_first_s = t_first
            self._data_clock_s = max(self._data_clock_s, t_first + n / channel.info.sample_rate_Hz)
            if state is not None and state.request.record_signals and block.channel in state.signals:
                in_run.append(block)
        if not in_run:
            return
        if state.writer is None:
            state.held.append((item, in_run))
            for block in in_run:
                if block.channel not in state.t_first_s:
                    state.t_first_s[block.channel] = block.t_first_s
                    state.first_counter[block.channel] = block.first_sample
                    state.expected[block.channel] = block.first_sample
                    state.written[block.channel] = 0
            if len(state.t_first_s) == len(state.signals) or len(state.held) >= _HOLD_BLOCKS:
                self._create_run(state)
            return
        self._append_blocks(state, in_run)

    def _create_run(self, state: _OpenRun) -> None:
        """Create the run in the file, now that the first sample time of its signals is known."""
        known = list(state.t_first_s.values())
        fallback = min(known) if known else state.t_start_s
        for name in state.signals:
            state.t_first_s.setdefault(name, fallback)
        request = state.request
        specs = [_signal_spec(c) for c in state.signals.values()]
        if not specs:  # a source with slow channels only: the run is two markers in /events
            state.writer = _SessionLevelRun(self._writer, request, state.t_start_s)
        else:
            state.writer = self._writer.begin_run(
                request.kind, specs, t_start_s=state.t_start_s, t_first_s=dict(state.t_first_s),
                step=request.step, setpoint_temperature_C=request.setpoint_temperature_C,
                speed_rpm=request.speed_rpm, preload_N=state.preload_N, label=state.label)
            state.run_id = state.writer.run_id
        for event in state.held_events:
            self._w_source_event(event)
        state.held_events = []
        held, state.held = state.held, []
        for _item, blocks in held:
            self._append_blocks(state, blocks)

    def _append_blocks(self, state: _OpenRun, blocks: list) -> None:
        arrays: dict[str, list[np.ndarray]] = {}  # per signal: consecutive blocks to write as one
        flags: dict[str, int] = {}
        host_ns = 0
        for block in blocks:
            info = state.signals[block.channel]
            fs = info.sample_rate_Hz
            samples = np.asarray(block.samples)
            block_flags = int(block.flags) & (FLAG_OVERFLOW | FLAG_GAP_BEFORE | FLAG_CLIPPED)
            if block.channel not in state.expected:  # started after the run was created
                state.expected[block.channel] = state.first_counter.setdefault(
                    block.channel, block.first_sample - self._late_start(state, block))
                state.written.setdefault(block.channel, 0)
            expected = state.expected[block.channel]
            jump = block.first_sample - expected
            if jump < 0:  # the counter went back: keep only the samples not seen yet
                samples = samples[-jump:]
                self._writer_run_event(state, block.t_first_s, "marker", block.channel,
                                       float(-jump), "sample counter went back; "
                                                     "samples seen before were dropped")
                jump = 0
            if block.flags & FLAG_OVERFLOW and jump == 0:
                self._writer_run_event(state, block.t_first_s, "gap", block.channel, 0.0,
                                       "source buffer overflow reported")
                self._summary.n_gaps += 1
            if jump > 0:
                t_gap = state.t_first_s[block.channel] + state.written[block.channel] / fs
                self._gap_event(state, block.channel, t_gap, jump,
                                self._gap_cause(state, block.channel, expected, jump,
                                                bool(block.flags & FLAG_OVERFLOW)))
                block_flags |= FLAG_GAP_BEFORE
                self._fill(state, block.channel, jump, arrays, flags)
            t0 = state.t_first_s[block.channel] + state.written[block.channel] / fs
            mask = _clipped(samples, info.range_min, info.range_max)
            channel = self._signal_state[block.channel]
            if mask is not None:
                block_flags |= FLAG_CLIPPED
                if not channel.in_overload:
                    k = int(np.argmax(mask))
                    count = int(mask.sum())
                    self._writer_run_event(
                        state, t0 + k / fs, "overload", block.channel,
                        float(samples[np.argmax(np.abs(samples))]),
                        f"{count} samples at or beyond [{info.range_min:g}, {info.range_max:g}] "
                        f"{info.unit}")
                channel.in_overload = bool(mask[-1])
            else:
                channel.in_overload = False
            if state.hits is not None and block.channel == state.hammer:
                state.hits.feed(samples, t0)
            pending = arrays.get(block.channel)
            if pending is not None and (block_flags or flags[block.channel]
                                        or sum(map(len, pending)) >= _BATCH_SAMPLES):
                # a flagged block is committed on its own, so its flag marks exactly it
                self._commit(state, arrays, flags, host_ns)
                arrays.clear()
                flags.clear()
                pending = None
            if pending is None:
                arrays[block.channel] = [samples]
                flags[block.channel] = block_flags
            else:
                pending.append(samples)
            host_ns = max(host_ns, int(block.host_time_ns))
            state.expected[block.channel] = block.first_sample + len(block.samples)
            state.written[block.channel] += len(samples)
            state.t_end_s = max(state.t_end_s, t0 + len(samples) / fs)
            self._summary.samples_written += len(samples)
        self._commit(state, arrays, flags, host_ns)

    def _late_start(self, state: _OpenRun, block) -> int:
        """A signal whose first block came after the run was created: NaN from the run's first
        sample time for it up to this block (a counter offset; negative values cut samples)."""
        fs = state.signals[block.channel].sample_rate_Hz
        return round((block.t_first_s - state.t_first_s[block.channel]) * fs)

    def _commit(self, state: _OpenRun, arrays: dict, flags: dict, host_ns: int) -> None:
        if arrays:
            blocks = {name: parts[0] if len(parts) == 1 else np.concatenate(parts)
                      for name, parts in arrays.items()}
            state.writer.append_many(blocks, flags=flags, host_time_ns=host_ns or None)

    def _fill(self, state: _OpenRun, name: str, n: int, arrays: dict, flags: dict) -> None:
        """NaN for ``n`` lost samples, so later samples keep their times."""
        dtype = np.dtype(state.signals[name].dtype)
        if arrays:
            self._commit(state, arrays, flags, 0)
            arrays.clear()
            flags.clear()
        while n > 0:
            k = min(n, _FILL_CHUNK)
            state.writer.append(name, np.full(k, np.nan, dtype), flags=FLAG_GAP_BEFORE)
            state.written[name] += k
            n -= k

    def _gap_cause(self, state: _OpenRun, name: str, expected: int, jump: int,
                   overflow: bool) -> str:
        drops = state.drops.get(name, [])
        dropped = sum(min(first + n, expected + jump) - max(first, expected)
                      for first, n in drops if first < expected + jump and first + n > expected)
        state.drops[name] = [(f, n) for f, n in drops if f >= expected + jump]
        if dropped >= jump:
            return "lost: recorder queue full (the writer fell behind)"
        if dropped:
            return f"lost: {dropped} in the recorder (queue full), {jump - dropped} by the source"
        return "lost by the source" + (" (buffer overflow)" if overflow else "")

    def _gap_event(self, state: _OpenRun, name: str, t_s: float, n: int, note: str) -> None:
        self._writer_run_event(state, t_s, "gap", name, float(n), f"{n} samples {note}")
        self._summary.n_gaps += 1

    def _writer_run_event(self, state: _OpenRun, t_s: float, kind: str, channel: str,
                          value: float, note: str) -> None:
        state.writer.append_event(t_s, kind, channel=channel, value=value, note=note)

    def _emit_final_hits(self, state: _OpenRun) -> None:
        for hit in state.hits.final_hits():
            if state.writer is not None:
                state.writer.append_event(hit.t_s, "hit", channel=state.hammer,
                                          value=hit.peak_N, note=hit.verdict)
            self._summary.n_hits += 1
            self._new_hits.append(hit)
            self._wake_main = True

    # ---- live view -----------------------------------------------------------------------
    def _call_live(self) -> None:
        levels, units = {}, {}
        for name, channel in self._signal_state.items():
            block = channel.last_block
            units[name] = channel.info.unit
            if block is not None and len(block):
                x = np.asarray(block, dtype=np.float64)
                levels[name] = (float(np.sqrt(np.mean(x * x))), float(np.max(np.abs(x))))
        state = self._run
        status = LiveStatus(
            t_s=self._data_clock_s,
            step=state.request.step if state else -1,
            setpoint_C=self._setpoint_C,
            run_id=state.run_id if state else None,
            run_kind=state.request.kind if state else None,
            levels=levels, units=units,
            temperatures_C=dict(self._series_latest),
            bearing_temperature_C=self._bearing.value_C,
            hits=list(state.hits.hits) if state and state.hits else [],
            new_hits=self._new_hits,
            soak=self._soak_tracker.status() if state and state.request.kind == "soak"
            and self._soak_tracker is not None else "",
            n_gaps=self._summary.n_gaps, samples_lost=self._summary.samples_lost,
            queue_depth=sum(q.qsize() for q in self._queues))
        self._new_hits = []
        try:
            self._live(status)
        except Exception:  # noqa: BLE001, S110 -- a broken display must not stop the recording
            pass


class _SessionContext:
    """Opens the session, runs the body, and always closes with the right exit status."""

    def __init__(self, recorder: Recorder, plan_dict: dict, n_units: int):
        self.recorder, self.plan_dict, self.n_units = recorder, plan_dict, n_units

    def __enter__(self) -> None:
        self.recorder._open(self.plan_dict)
        self.recorder._n_units = max(self.n_units, 1)

    def __exit__(self, exc_type, exc, tb) -> bool:
        r = self.recorder
        if exc_type is None:
            with r._cond:
                status = r._stop_status or ("success", "")
        elif issubclass(exc_type, _Stopped):
            status = r._stop_status or ("fail", "stopped")
        elif issubclass(exc_type, KeyboardInterrupt):
            r.stop("abort", "interrupted by the operator")
            status = r._stop_status
        elif issubclass(exc_type, RigError):
            r.stop("fail", str(exc))
            status = r._stop_status
        else:
            r.stop("fail", f"{exc_type.__name__}: {exc}")
            status = r._stop_status
        r._close(*status)
        if r._progress is not None and r._summary.exit_status == "success":
            r._progress(1.0, "done")
        # the summary says how it ended; a bug (not a RigError) still propagates
        return exc_type is None or issubclass(exc_type, (_Stopped, KeyboardInterrupt, RigError))


class _SessionLevelRun:
    """A run with no signal to hold (a CAN-only soak): the store wants at least one signal per
    run, so its window is marked by two ``marker`` events and its events go to ``/events``."""

    run_id = None

    def __init__(self, writer: SessionWriter, request: RunRequest, t_start_s: float):
        self._writer, self._request = writer, request
        writer.append_event(t_start_s, "marker", value=request.step,
                            note=f"{request.kind} begins (no signal channels: no run group)")

    def append_event(self, t_s, kind, **kw) -> None:
        self._writer.append_event(t_s, kind, **kw)

    def end(self, *, t_end_s: float, exit_status: str = "success", reason: str = "") -> None:
        self._writer.append_event(t_end_s, "marker", value=self._request.step,
                                  note=f"{self._request.kind} ends: {exit_status} {reason}"[:80])


def _signal_spec(c: ChannelInfo) -> SignalSpec:
    return SignalSpec(name=c.name, role=c.role, unit=c.unit, sample_rate_Hz=c.sample_rate_Hz,
                      location=c.location, direction=c.direction, sensor=c.sensor,
                      sensitivity=c.sensitivity, sensitivity_unit=c.sensitivity_unit,
                      range_min=c.range_min, range_max=c.range_max, dtype=c.dtype)


def _clipped(x: np.ndarray, range_min: float, range_max: float) -> np.ndarray | None:
    """The overload mask of a block, or None when nothing is at or beyond the range (checked
    with min and max first: no mask is built for the common, clean block)."""
    if x.size == 0 or (x.max() < range_max and x.min() > range_min):
        return None
    mask = clipped_mask(x, range_min, range_max)
    return mask if mask is not None and mask.any() else None


def _merge(items: list[_Item]) -> _Item:
    out = SourceOutput()
    drops = []
    frames = []
    for item in items:
        out.blocks += item.output.blocks
        out.series += item.output.series
        out.events += item.output.events
        out.run_complete = out.run_complete or item.output.run_complete
        if item.output.can_frames is not None and len(item.output.can_frames):
            frames.append(item.output.can_frames)
        drops += item.drops
    if frames:
        out.can_frames = np.concatenate(frames)
    return _Item(items[0].seq, items[0].reader, out, drops)


def _without_blocks(item: _Item) -> _Item:
    """A read that found the queue full: its signal blocks are lost (and counted)."""
    out = item.output
    drops = item.drops + [(b.channel, b.first_sample, len(b.samples)) for b in out.blocks]
    kept = SourceOutput(blocks=[], series=out.series, events=out.events,
                        can_frames=out.can_frames, run_complete=out.run_complete)
    series_kept = sum(len(c.t_s) for c in kept.series)
    if series_kept > 100_000:  # the writer is stuck: do not let slow data grow without bound
        drops += [(c.channel, 0, len(c.t_s)) for c in kept.series]
        kept.series = []
    return _Item(item.seq, item.reader, kept, drops)


def _quietly(fn: Callable[[], object]) -> None:
    try:
        fn()
    except Exception:  # noqa: BLE001, S110 -- shutting down: the first error is the one reported
        pass
