"""Recordings made elsewhere -> session files: LabVIEW TDMS (npTDMS) and CSV.

A channel map (TOML) says what each recorded channel is and how the data group into runs::

    [import]
    bearing = "B7007C"
    kind = "impact"              # the kind of every run when there is no [[runs]] table
    time_column = "t_s"          # CSV only: the time column, seconds

    [[channels]]
    source = "Force"             # TDMS channel name (in every run's group) or CSV column
    name = "force"               # the signal's name in the session (default: source)
    role = "hammer_force"
    unit = "N"
    sensitivity = 0.00225        # kept as metadata ...
    sensitivity_unit = "V/N"
    scale = "volts"              # ... and used when the values are volts: "volts" divides by it,
                                 # "engineering" (default) takes them as they are
    range_min = -2222.0          # optional measuring range (samples at/beyond it: FLAG_CLIPPED)
    range_max = 2222.0
    series = false               # true: a slow channel, written to /series for the session

    [[runs]]                     # optional: one run per TDMS group, or a CSV time window
    group = "Impact 20C"         # TDMS group (or t_start_s / t_end_s for CSV)
    kind = "impact"
    step = 0
    setpoint_temperature_C = 20.0
    speed_rpm = 0.0
    label = "first heating"

TDMS times: the sample rate is ``1 / wf_increment`` and sample 0 of a channel is at
``wf_start_offset`` (plus ``wf_start_time`` relative to the earliest one in the file). A torn last
segment (the channels of a group of unequal length, as LabVIEW leaves a file when it stops
mid-write) is truncated to the shortest channel and reported: a warning and a ``marker`` event in
the run saying how many samples were cut.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from daq.monitor import clipped_mask
from daq.plan import _Table
from daq.store import FLAG_CLIPPED, ROLES, UNITS, SeriesSpec, SessionWriter, SignalSpec
from rigsim.errors import BadFileError, ConfigError, DriverError
from rigsim.tomlfile import read_toml

_CHUNK = 1 << 20
_RUN_KINDS = ("impact", "vibration", "soak")


@dataclass
class ImportResult:
    run_ids: list[str] = field(default_factory=list)
    samples: int = 0
    warnings: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class _ChannelMap:
    source: str
    name: str
    role: str
    unit: str
    sensitivity: float
    sensitivity_unit: str
    volts: bool
    location: str
    direction: str
    sensor: str
    range_min: float
    range_max: float
    series: bool


@dataclass(frozen=True)
class _RunMap:
    kind: str
    group: str | None
    t_start_s: float | None
    t_end_s: float | None
    step: int
    setpoint_temperature_C: float
    speed_rpm: float
    preload_N: float
    label: str


@dataclass
class _Map:
    path: str
    bearing: str
    kind: str | None
    time_column: str
    channels: list[_ChannelMap]
    runs: list[_RunMap]
    raw: dict


def import_file(path: str | Path, out: str | Path, *, map_path: str | Path | None,
                overwrite: bool = False) -> ImportResult:
    """Import ``path`` (``.tdms`` or ``.csv``) into the session file ``out``."""
    path, out = Path(path), Path(out)
    if not path.is_file():
        raise BadFileError(f"{path}: no such file")
    if map_path is None:
        raise ConfigError(f"{path}: give --map MAP.toml naming each channel's role and unit")
    channel_map = load_map(map_path)
    suffix = path.suffix.lower()
    if suffix == ".tdms":
        return _import_tdms(path, out, channel_map, overwrite)
    if suffix == ".csv":
        return _import_csv(path, out, channel_map, overwrite)
    raise BadFileError(f"{path}: not a .tdms or .csv file")


# ---- the map ---------------------------------------------------------------------------------
def load_map(path: str | Path) -> _Map:
    path = Path(path)
    document = read_toml(path, "channel map")
    top = _Table(document, str(path), "")
    top.allow("import", "channels", "runs")
    head = top.table("import", required=False) or _Table({}, str(path), "import")
    head.allow("bearing", "kind", "time_column")
    bearing = head.string("bearing", default="B7007C")
    kind = head.string("kind", default="", choices=("", *_RUN_KINDS)) or None
    time_column = head.string("time_column", default="t_s")
    channels = []
    for table in top.array_of_tables("channels"):
        table.allow("source", "name", "role", "unit", "sensitivity", "sensitivity_unit", "scale",
                    "location", "direction", "sensor", "range_min", "range_max", "series")
        source = table.string("source")
        sensitivity = table.number("sensitivity", default=math.nan, minimum=0.0,
                                   exclusive_minimum=True)
        scale = table.string("scale", default="engineering", choices=("engineering", "volts"))
        if scale == "volts" and math.isnan(sensitivity):
            raise ConfigError(f"{table.where}: scale = 'volts' needs the sensitivity")
        series = table.data.get("series", False)
        if not isinstance(series, bool):
            raise ConfigError(f"{table.where}: series = {series!r} must be true or false")
        channels.append(_ChannelMap(
            source=source, name=table.string("name", default=source),
            role=table.string("role", choices=ROLES), unit=table.string("unit", choices=UNITS),
            sensitivity=sensitivity, sensitivity_unit=table.string("sensitivity_unit", default=""),
            volts=scale == "volts", location=table.string("location", default=""),
            direction=table.string("direction", default=""),
            sensor=table.string("sensor", default=""),
            range_min=table.number("range_min", default=-math.inf),
            range_max=table.number("range_max", default=math.inf), series=series))
    if not channels:
        raise ConfigError(f"{path}: 'channels' is empty: map at least one channel")
    names = [c.name for c in channels]
    if len(set(names)) != len(names):
        raise ConfigError(f"{path}: channel names repeat: {names}")
    runs = []
    if "runs" in document:
        for table in top.array_of_tables("runs"):
            table.allow("group", "kind", "t_start_s", "t_end_s", "step", "setpoint_temperature_C",
                        "speed_rpm", "preload_N", "label")
            step = table.data.get("step", -1)
            if isinstance(step, bool) or not isinstance(step, int):
                raise ConfigError(f"{table.where}: step = {step!r} is not a whole number")
            runs.append(_RunMap(
                kind=table.string("kind", choices=_RUN_KINDS),
                group=table.string("group", default="") or None,
                t_start_s=table.number("t_start_s", default=None),
                t_end_s=table.number("t_end_s", default=None), step=step,
                setpoint_temperature_C=table.number("setpoint_temperature_C", default=math.nan),
                speed_rpm=table.number("speed_rpm", default=0.0, minimum=0.0),
                preload_N=table.number("preload_N", default=math.nan),
                label=table.string("label", default="")))
    elif kind is None:
        raise ConfigError(f"{path}: no [[runs]] and no import.kind: say what kind of run the "
                          "recording is")
    return _Map(str(path), bearing, kind, time_column, channels, runs, document)


# ---- TDMS ------------------------------------------------------------------------------------
def _import_tdms(path: Path, out: Path, cmap: _Map, overwrite: bool) -> ImportResult:
    try:
        from nptdms import TdmsFile
    except ImportError:
        raise DriverError("reading TDMS needs npTDMS: pip install 'bearing-rig[tdms]'") from None

    logger = logging.getLogger("nptdms")
    level = logger.level
    logger.setLevel(logging.ERROR)  # a torn segment is reported here, once, in one line
    try:
        tdms = TdmsFile.read(path)
    except Exception as exc:  # noqa: BLE001 -- npTDMS raises several kinds for a bad file
        raise BadFileError(f"{path}: not a readable TDMS file: {exc}") from None
    finally:
        logger.setLevel(level)
    groups = {g.name: g for g in tdms.groups()}
    runs = cmap.runs or [_RunMap(cmap.kind, name, None, None, -1, math.nan, 0.0, math.nan, "")
                         for name in groups]
    t0 = _earliest_start(tdms)
    result = ImportResult()
    plans = []
    for i, run in enumerate(runs):
        where = f"{cmap.path}: runs[{i}]" if cmap.runs else cmap.path
        group_name = run.group if run.group is not None else (next(iter(groups)) if len(groups) == 1
                                                              else None)
        if group_name is None or group_name not in groups:
            raise ConfigError(f"{where}: no group {run.group!r} in {path} (groups: "
                              f"{', '.join(groups)})")
        group = groups[group_name]
        present = {c.name: c for c in group.channels()}
        data = {}
        for c in cmap.channels:
            if c.source not in present:
                raise ConfigError(f"{where}: no channel {c.source!r} in group {group_name!r} of "
                                  f"{path} (channels: {', '.join(present)})")
            ch = present[c.source]
            increment = ch.properties.get("wf_increment")
            if not increment or not increment > 0:
                raise BadFileError(f"{path}: {group_name}/{c.source} has no wf_increment (sample "
                                   "interval): cannot place its samples in time")
            start = float(ch.properties.get("wf_start_offset", 0.0) or 0.0)
            start += _start_time_s(ch, t0)
            data[c.name] = (np.asarray(ch[:], dtype=np.float64), 1.0 / float(increment), start)
        plans.append((run, group_name, data))
    _write(out, cmap, plans, overwrite, source=str(path), result=result)
    return result


def _earliest_start(tdms) -> np.datetime64 | None:
    starts = [c.properties.get("wf_start_time") for g in tdms.groups() for c in g.channels()]
    starts = [np.datetime64(s, "ns") for s in starts if s is not None]
    return min(starts) if starts else None


def _start_time_s(channel, t0) -> float:
    start = channel.properties.get("wf_start_time")
    if start is None or t0 is None:
        return 0.0
    return float((np.datetime64(start, "ns") - t0) / np.timedelta64(1, "ns")) / 1e9


# ---- CSV -------------------------------------------------------------------------------------
def _import_csv(path: Path, out: Path, cmap: _Map, overwrite: bool) -> ImportResult:
    import pandas as pd

    try:
        table = pd.read_csv(path)
    except Exception as exc:  # noqa: BLE001 -- pandas' parser errors are many
        raise BadFileError(f"{path}: not a readable CSV file: {exc}") from None
    if cmap.time_column not in table.columns:
        raise ConfigError(f"{cmap.path}: import.time_column {cmap.time_column!r} is not a column "
                          f"of {path} (columns: {', '.join(map(str, table.columns))})")
    try:
        t = table[cmap.time_column].to_numpy(dtype=np.float64)
    except (TypeError, ValueError):
        raise BadFileError(f"{path}: time column {cmap.time_column!r} is not numeric") from None
    if t.size < 2 or not np.all(np.isfinite(t)):
        raise BadFileError(f"{path}: the time column needs at least two finite values")
    dt = np.diff(t)
    period = float(np.median(dt))
    if not period > 0 or np.max(np.abs(dt - period)) > 1e-3 * period:
        raise BadFileError(f"{path}: column {cmap.time_column!r} is not evenly spaced (median "
                           f"step {period:g} s, worst {dt[np.argmax(np.abs(dt - period))]:g} s)")
    fs = 1.0 / period
    columns = {}
    for c in cmap.channels:
        if c.source not in table.columns:
            raise ConfigError(f"{cmap.path}: no column {c.source!r} in {path}")
        try:
            columns[c.name] = table[c.source].to_numpy(dtype=np.float64)
        except (TypeError, ValueError):
            raise BadFileError(f"{path}: column {c.source!r} is not numeric") from None
    runs = cmap.runs or [_RunMap(cmap.kind, None, None, None, -1, math.nan, 0.0, math.nan, "")]
    plans = []
    for i, run in enumerate(runs):
        lo = 0 if run.t_start_s is None else int(np.searchsorted(t, run.t_start_s - period / 2))
        hi = t.size if run.t_end_s is None else int(np.searchsorted(t, run.t_end_s - period / 2))
        if hi <= lo:
            raise ConfigError(f"{cmap.path}: runs[{i}]: no samples between t_start_s and t_end_s")
        data = {name: (x[lo:hi], fs, float(t[lo])) for name, x in columns.items()}
        plans.append((run, None, data))
    result = ImportResult()
    _write(out, cmap, plans, overwrite, source=str(path), result=result)
    return result


# ---- writing ---------------------------------------------------------------------------------
def _write(out: Path, cmap: _Map, plans: list, overwrite: bool, *, source: str,
           result: ImportResult) -> None:
    series_maps = [c for c in cmap.channels if c.series]
    signal_maps = [c for c in cmap.channels if not c.series]
    series = [SeriesSpec(c.name, c.role, c.unit, location=c.location, sensor=c.sensor,
                         source=f"{source}: {c.source}") for c in series_maps]
    rig = {"imported_from": source, "channel_map": cmap.raw}
    writer = SessionWriter.create(out, rig=rig, plan={}, bearing=cmap.bearing, series=series,
                                  overwrite=overwrite)
    with writer:
        series_data: dict[str, list] = {c.name: [] for c in series_maps}
        for run, group, data in plans:
            where = f"group {group!r}" if group else "the recording"
            lengths = {c.name: data[c.name][0].size for c in signal_maps}
            n = min(lengths.values(), default=0)
            torn = max(lengths.values(), default=0) - n
            if torn:
                detail = ", ".join(f"{name} {k}" for name, k in lengths.items())
                result.warnings.append(f"{source}: {where}: channels of unequal length ({detail}): "
                                       f"a torn last segment; truncated to {n} samples")
            for c in series_maps:
                x, fs, start = data[c.name]
                series_data[c.name].append((start + np.arange(x.size) / fs, _scaled(x, c)))
            if not signal_maps:
                continue
            specs = [SignalSpec(c.name, c.role, c.unit, data[c.name][1], location=c.location,
                                direction=c.direction, sensor=c.sensor,
                                sensitivity=c.sensitivity, sensitivity_unit=c.sensitivity_unit,
                                range_min=c.range_min, range_max=c.range_max, dtype="float64")
                     for c in signal_maps]
            firsts = {c.name: data[c.name][2] for c in signal_maps}
            t_start = min(firsts.values())
            t_end = max(firsts[c.name] + n / data[c.name][1] for c in signal_maps)
            run_writer = writer.begin_run(run.kind, specs, t_start_s=t_start, t_first_s=firsts,
                                          step=run.step,
                                          setpoint_temperature_C=run.setpoint_temperature_C,
                                          speed_rpm=run.speed_rpm, preload_N=run.preload_N,
                                          label=run.label or (group or ""))
            for a in range(0, n, _CHUNK):
                blocks, flags = {}, {}
                for c in signal_maps:
                    x = _scaled(data[c.name][0][a:a + _CHUNK][:n - a], c)
                    mask = clipped_mask(x, c.range_min, c.range_max)
                    flags[c.name] = FLAG_CLIPPED if mask is not None and mask.any() else 0
                    blocks[c.name] = x
                run_writer.append_many(blocks, flags=flags)
            if torn:
                run_writer.append_event(t_end, "marker", value=float(torn),
                                        note=f"torn last segment: {torn} samples cut (unequal "
                                             "channel lengths)")
            run_writer.end(t_end_s=t_end)
            result.run_ids.append(run_writer.run_id)
            result.samples += n * len(signal_maps)
        for name, pieces in series_data.items():
            if pieces:
                t = np.concatenate([p[0] for p in pieces])
                v = np.concatenate([p[1] for p in pieces])
                order = np.argsort(t, kind="stable")
                writer.append_series(name, t[order], v[order])
                result.samples += t.size


def _scaled(x: np.ndarray, c: _ChannelMap) -> np.ndarray:
    return x / c.sensitivity if c.volts else x
