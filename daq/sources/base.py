"""The source protocol: what every driver offers the recorder.

A source describes its channels, is started with the session's time origin, is read repeatedly
(each read returns what arrived since the last one) and is stopped. Two kinds of channel:

- ``"signal"``: regularly sampled (hammer force, displacement, acceleration). Delivered as
  :class:`SourceBlock` with the source's own sample counter ``first_sample``: a jump in the
  counter means samples were lost, and the recorder writes a ``gap`` event instead of hiding it.
- ``"series"``: slow and irregular (temperatures, speed, heater power from CAN or a slow
  module). Delivered as :class:`SeriesChunk` with session times; they go to ``/series``.

Everything is SI; times are session time ``t_s`` in seconds from ``t0_ns`` (the argument of
:meth:`Source.start`).

Run requests. A plan asks for runs (impact, vibration, soak). A source that *produces* runs on
demand (the simulator, a replay) says so by returning ``True`` from :meth:`BaseSource.begin_run`
and marks the read that delivers the last data of the run with ``SourceOutput.run_complete``. A
streaming source (a DAQ card, a CAN bus) returns ``False``: the recorder then decides when the run
is over (duration reached, hits captured) and asks the operator for what the rig cannot do itself.

Pacing. A source whose data arrive in real time (hardware, the simulator with ``--realtime``,
a replay at its original timing) has ``paced = True``: if the writer falls behind, the recorder
drops blocks and records a gap, because waiting would overflow the driver's buffer. A source that
makes data on demand (the simulator in simulated time, a replay as fast as possible) has
``paced = False``: the recorder waits for room in its queue instead, since waiting loses nothing.

Constructor keywords. :func:`daq.sources.open_source` passes keyword arguments to the class;
``rig acquire`` passes these (a class takes the ones it needs and may take more):

- ``sim``: ``rig_path`` (str | None: None is the default rig), ``seed`` (int), ``realtime`` (bool),
  ``block_duration_s`` (float).
- ``can``: ``interface``, ``channel``, ``bitrate`` (each None when not given, so python-can's
  config file and its environment variables ``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``
  apply), ``config_file`` (str | None, python-can's config file, or ``CAN_CONFIG``),
  ``bus_options`` (dict[str, str], from ``--bus-option KEY=VALUE``), ``rig_path`` (str | None: the
  rig description whose DBC file decodes the frames).
- ``nidaqmx``: ``config_path`` (the DAQ configuration TOML, see ``daq.sources.nidaqmx``).
- ``replay``: ``path`` (the session file), ``realtime`` (bool: original timing or as fast as
  possible).

Threads: :meth:`Source.read` is called from the recorder's reader thread, everything else from
the main thread, so a source guards its state with a lock where the two meet. ``channels()`` and
``dbc_text`` must be known once the source is constructed (the session file declares every
series and ``/can/frames`` before recording starts).

Errors: an unreachable device or a missing driver raises :class:`rigsim.errors.DriverError`, a bad
option :class:`rigsim.errors.ConfigError`, each with one line.
"""
from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

# Commit-log flag bits (SCHEMA 1.4); the same values as daq.store's FLAG_*.
FLAG_OVERFLOW = 1
FLAG_GAP_BEFORE = 2
FLAG_CLIPPED = 4

SIGNAL = "signal"
SERIES = "series"


@dataclass(frozen=True)
class ChannelInfo:
    """One channel a source offers. The fields are those of ``daq.store.SignalSpec`` and
    ``SeriesSpec`` (SCHEMA 1.3 and 1.5); ``kind`` says which of the two it becomes."""

    name: str
    role: str
    unit: str
    kind: str  # SIGNAL (regular, fast) or SERIES (slow, irregular)
    sample_rate_Hz: float = math.nan
    location: str = ""
    direction: str = ""
    sensor: str = ""
    source: str = ""
    sensitivity: float = math.nan
    sensitivity_unit: str = ""
    range_min: float = -math.inf
    range_max: float = math.inf
    dtype: str = "float32"


@dataclass
class SourceBlock:
    """Consecutive samples of one ``"signal"`` channel.

    ``first_sample`` is the source's own counter of that channel's samples since ``start``: the
    next block should start at ``first_sample + len(samples)``; a larger value means samples were
    lost. ``t_first_s`` is the session time of the block's first sample when the source knows it
    (the simulator, a replay, a DAQ card with its start time); NaN lets the recorder estimate it
    from ``host_time_ns``.
    """

    channel: str
    first_sample: int
    samples: np.ndarray
    host_time_ns: int
    flags: int = 0  # FLAG_OVERFLOW when the source's own buffer overflowed
    t_first_s: float = math.nan


@dataclass
class SeriesChunk:
    """Samples of one ``"series"`` channel at session times ``t_s`` (non-decreasing)."""

    channel: str
    t_s: np.ndarray
    value: np.ndarray


@dataclass
class SourceEvent:
    """Something the source noticed: ``bus_error``, ``gap`` (value = frames lost), ``marker``."""

    t_s: float
    kind: str
    channel: str = ""
    value: float = math.nan
    note: str = ""


@dataclass
class SourceOutput:
    """What one :meth:`Source.read` returns."""

    blocks: list[SourceBlock] = field(default_factory=list)
    series: list[SeriesChunk] = field(default_factory=list)
    events: list[SourceEvent] = field(default_factory=list)
    can_frames: np.ndarray | None = None  # structured, SCHEMA 1.7 fields, for /can/frames
    run_complete: bool = False  # the source delivered the last data of the requested run

    def is_empty(self) -> bool:
        return not (self.blocks or self.series or self.events or self.run_complete
                    or (self.can_frames is not None and len(self.can_frames)))

    def n_samples(self) -> int:
        return sum(len(b.samples) for b in self.blocks)


@dataclass(frozen=True)
class RunRequest:
    """A run the plan asks for, as handed to :meth:`BaseSource.begin_run`.

    ``kind`` is ``"impact"``, ``"vibration"`` or ``"soak"``. Durations in seconds, speed in rpm,
    temperatures in degC (the units of the plan and of the session file's run attributes).
    """

    kind: str
    step: int = -1
    setpoint_temperature_C: float = math.nan
    speed_rpm: float = 0.0
    duration_s: float = math.nan  # vibration and soak runs
    n_hits: int = 0  # impact runs
    record_length_s: float = math.nan  # impact: the record kept after each hit
    hit_interval_s: float = math.nan  # impact: time between hits (simulator)
    trigger_level_N: float = math.nan
    pretrigger_s: float = math.nan
    record_signals: bool = True  # False: a soak that only logs the slow channels
    # soak runs: over after duration_s and, when settle_band_C is set, once the mean bearing
    # temperature stayed within the band of the setpoint for settle_time_s (see daq.monitor)
    settle_band_C: float = math.nan
    settle_time_s: float = 0.0
    timeout_s: float = math.nan


@runtime_checkable
class Source(Protocol):
    """The protocol the recorder codes against (INTERFACES.md, "daq.sources")."""

    dbc_text: str | None

    def channels(self) -> list[ChannelInfo]: ...

    def start(self, t0_ns: int) -> None: ...

    def read(self, timeout_s: float = 0.1) -> SourceOutput: ...

    def stop(self) -> None: ...

    def send_setpoint(self, *, temperature_C: float | None = None,
                      speed_rpm: float | None = None) -> bool: ...


class BaseSource(ABC):
    """Defaults for the optional parts of the protocol; sources may subclass it.

    The recorder calls these methods on any source, falling back to the same defaults when a
    source does not define them (:func:`call_optional`).
    """

    name: str = "source"
    dbc_text: str | None = None
    paced: bool = True
    bearing: str = "B7007C"

    _t0_ns: int = 0

    @abstractmethod
    def channels(self) -> list[ChannelInfo]:
        """The channels this source offers."""

    def start(self, t0_ns: int) -> None:
        self._t0_ns = int(t0_ns)

    @abstractmethod
    def read(self, timeout_s: float = 0.1) -> SourceOutput:
        """What arrived since the last read; waits at most ``timeout_s`` for something."""

    def stop(self) -> None:
        pass

    def send_setpoint(self, *, temperature_C: float | None = None,
                      speed_rpm: float | None = None) -> bool:
        """True when the rig accepted the setpoint; False: the operator must set it."""
        return False

    def begin_run(self, request: RunRequest) -> bool:
        """True when the source produces this run itself and ends it with ``run_complete``."""
        return False

    def end_run(self) -> None:
        pass

    def run_truth(self) -> dict | None:
        """Ground truth of the run that just ended (SCHEMA 1.8), simulated sources only."""
        return None

    def now_s(self) -> float:
        """The source's current session time (the simulator's clock is simulated)."""
        return (time.time_ns() - self._t0_ns) / 1e9

    def description(self) -> dict:
        """JSON-able description of the rig and the source, for the session's ``rig`` attribute."""
        return {"source": self.name,
                "channels": [channel_to_dict(c) for c in self.channels()]}


_DEFAULTS = {name: getattr(BaseSource, name) for name in
             ("begin_run", "end_run", "run_truth", "now_s", "description", "send_setpoint")}


def call_optional(source: object, method: str, *args, **kwargs):
    """Call an optional protocol method, with :class:`BaseSource`'s default when it is absent."""
    bound = getattr(source, method, None)
    if bound is not None:
        return bound(*args, **kwargs)
    if method == "now_s":
        return (time.time_ns() - getattr(source, "_t0_ns", 0)) / 1e9
    if method == "description":
        return {"source": getattr(source, "name", type(source).__name__),
                "channels": [channel_to_dict(c) for c in source.channels()]}
    return _DEFAULTS[method](source, *args, **kwargs)


def channel_to_dict(channel: ChannelInfo) -> dict:
    """A JSON-able dict of a channel (infinite ranges and NaN become None)."""
    out = {}
    for key, value in channel.__dict__.items():
        if isinstance(value, float) and not math.isfinite(value):
            value = None
        out[key] = value
    return out
