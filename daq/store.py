"""The session file (SCHEMA.md section 1): writing, reading, validating and repairing it.

This is the only module of the project that knows HDF5 paths. Everything is SI; times are session
time ``t_s`` in seconds from the file's ``t0_ns``.

Crash safety rests on two things:

- **SWMR** (single writer, multiple readers; ``libver="latest"``): the writer flushes after every
  block, and a process killed at any moment leaves a file whose flushed blocks are intact. SWMR
  forbids creating groups, datasets or attributes, so every object of a run is created first and
  SWMR is switched on afterwards; between runs the file is closed and reopened without SWMR to
  write the run's end attributes, the truth and the next run's objects.
- **The commit log** (``/runs/<run_id>/commits``): a row is appended only after the block's data
  was flushed, so the samples up to the end of a signal's last committed block are data and
  anything beyond it (a block caught mid-write, a phantom all-zero block) is not. Readers never
  return a sample beyond it.

A killed writer leaves the superblock's status flags set, so a normal open fails; readers here
fall back to a SWMR read-only open, or to a view of the file with the flags cleared in a copy of
the superblock (and warn), and :func:`repair` clears the flags on disk, truncates every signal to
its commit log and marks what never ended as failed (see :func:`repair`).

A full disk ends the session with exit status "fail" and DiskFullError: the writer keeps
``reserve_bytes`` free (checked against the disk and RLIMIT_FSIZE) and holds 1 MiB (plus what
the file may grow between two checks) of disk blocks just past the end of the session file itself (``fallocate`` with FALLOC_FL_KEEP_SIZE:
the file's size does not change, HDF5's writes past its end land in them), so the end
attributes still fit even when another process fills the disk at that very moment -- blocks no
one else can take, where a ballast file deleted to make room could be filled by that process
first (seen: a damaged root attribute heap). Where the platform or the filesystem cannot
preallocate, a ballast file ``<name>.reserve`` beside the session is the fallback. A handle
whose flush failed is never
closed normally (HDF5 would keep it dirty and crash at exit) -- see
:meth:`SessionWriter._abandon`.
"""
from __future__ import annotations

import errno
import json
import math
import os
import re
import threading
import time
import uuid
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, fields
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any, Self

import h5py
import numpy as np

from daq import superblock
from rigsim.errors import BadFileError, ConfigError, RigError
from rigsim.version import SOFTWARE

if TYPE_CHECKING:  # pandas is imported where a DataFrame is built
    import pandas as pd

# ---- the contract -----------------------------------------------------------------------------
FORMAT = "rig-session"
FORMAT_VERSION = 1

ROLES = ("hammer_force", "displacement", "acceleration", "bearing_temperature",
         "ambient_temperature", "spindle_speed", "heater_power")
UNITS = ("N", "m", "m/s^2", "degC", "rpm", "W")
DIRECTIONS = ("", "x", "y", "radial", "axial")
RUN_KINDS = ("impact", "vibration", "soak")
EXIT_STATUSES = ("success", "abort", "fail")
EVENT_KINDS = ("hit", "overload", "gap", "bus_error", "setpoint", "marker")
SIGNAL_DTYPES = ("float32", "float64")

FLAG_OVERFLOW = 1       # the source's buffer overflowed before this block
FLAG_GAP_BEFORE = 2     # samples were lost before this block
FLAG_CLIPPED = 4        # the block holds samples at or beyond the measuring range
_ALL_FLAGS = FLAG_OVERFLOW | FLAG_GAP_BEFORE | FLAG_CLIPPED

COMMIT_DTYPE = np.dtype([("signal", "S32"), ("first_sample", "<u8"), ("n_samples", "<u4"),
                         ("host_time_ns", "<i8"), ("flags", "<u4")])
EVENT_DTYPE = np.dtype([("t_s", "<f8"), ("kind", "S16"), ("channel", "S32"), ("value", "<f8"),
                        ("note", "S80")])
CAN_FRAME_DTYPE = np.dtype([("t_s", "<f8"), ("arbitration_id", "<u4"), ("is_extended", "u1"),
                            ("is_fd", "u1"), ("is_error", "u1"), ("dlc", "u1"),
                            ("data", "u1", (64,))])

REPAIRED_REASON = "recorder died; repaired"

_RUN_ID = re.compile(r"^run-(\d{4,})$")
_CREATED_UTC = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z$")

# No HDF5 file locks, for readers or the writer: a reader's shared lock (taken while the writer is
# in SWMR mode, which holds none) would make the writer's reopen between runs fail and end the
# recording. One process writes a session; the SWMR protocol, not a lock, keeps readers safe.
_READ_KW: dict[str, Any] = {"locking": False}
_LIBVER = "latest"   # SWMR needs the v110+ file format; "latest" is what was measured crash-safe
_SERIES_CHUNK = 1024
_TABLE_CHUNK = 256
_COMMIT_CHUNK = 512
_DEFAULT_RESERVE_BYTES = 8 * 1024 * 1024
_END_ATTRS_ROOM = 256 * 1024   # what writing the end attributes may need, with a margin


class DiskFullError(RigError):
    """The disk (or the file-size limit) is full; the session was closed with exit status fail."""


@dataclass(frozen=True)
class SignalSpec:
    """One regularly sampled channel (SCHEMA 1.3); values in ``unit``, already scaled."""
    name: str
    role: str
    unit: str
    sample_rate_Hz: float
    location: str = ""
    direction: str = ""
    sensor: str = ""
    sensitivity: float = float("nan")
    sensitivity_unit: str = ""
    range_min: float = -math.inf
    range_max: float = math.inf
    dtype: str = "float32"

    def check(self) -> None:
        """Raise ConfigError when the spec breaks the contract."""
        where = f"signal {self.name!r}"
        _check_name(self.name, where)
        _check_choice(self.role, ROLES, f"{where}: role")
        _check_choice(self.unit, UNITS, f"{where}: unit")
        _check_choice(self.direction, DIRECTIONS, f"{where}: direction")
        _check_choice(self.dtype, SIGNAL_DTYPES, f"{where}: dtype")
        if not (math.isfinite(self.sample_rate_Hz) and self.sample_rate_Hz > 0):
            raise ConfigError(f"{where}: sample_rate_Hz must be a positive number, "
                              f"got {self.sample_rate_Hz!r}")
        if not self.range_min < self.range_max:
            raise ConfigError(f"{where}: range_min {self.range_min} must be below range_max "
                              f"{self.range_max}")


@dataclass(frozen=True)
class SeriesSpec:
    """One slow, irregularly sampled channel recorded across the session (SCHEMA 1.5)."""
    name: str
    role: str
    unit: str
    location: str = ""
    sensor: str = ""
    source: str = ""

    def check(self) -> None:
        where = f"series {self.name!r}"
        _check_name(self.name, where)
        _check_choice(self.role, ROLES, f"{where}: role")
        _check_choice(self.unit, UNITS, f"{where}: unit")


# =============================================================================================
# Writing
# =============================================================================================


def _truth_value(value):
    """A truth attribute as Python: scalars as float, arrays as lists, text as str."""
    if isinstance(value, (bytes, str)):
        return value.decode() if isinstance(value, bytes) else value
    array = np.asarray(value)
    return float(array) if array.ndim == 0 else array.tolist()

class SessionWriter:
    """Writes one session file. Create it with :meth:`SessionWriter.create`.

    Usable as a context manager: leaving normally closes with ``"success"``, an exception closes
    with ``"fail"`` and the exception as reason, KeyboardInterrupt with ``"abort"``.
    """

    def __init__(self, path: Path, t0_ns: int, swmr: bool, reserve_bytes: int) -> None:
        self.path = path
        self.t0_ns = t0_ns
        self._swmr = swmr
        self._reserve_bytes = reserve_bytes
        self._file: h5py.File | None = None
        self._in_swmr = False
        self._run: RunWriter | None = None
        self._n_runs = 0
        self._closed = False
        self._series: dict[str, tuple[h5py.Dataset, h5py.Dataset]] = {}
        self._series_last_t: dict[str, float] = {}
        self._events: h5py.Dataset | None = None
        self._can: h5py.Dataset | None = None
        self._bytes_since_check = 0
        self._last_space_check = 0.0
        self._failing = False
        self._ballast: Path | None = None
        self._tail: _TailReserve | None = None

    # ---- creation ---------------------------------------------------------------------------
    @classmethod
    def create(cls, path: str | os.PathLike, *, rig: Mapping[str, Any],
               plan: Mapping[str, Any] | None = None, bearing: str = "B7007C",
               series: Sequence[SeriesSpec] = (), can_dbc: str | None = None,
               t0_ns: int | None = None, swmr: bool = True, overwrite: bool = False,
               reserve_bytes: int = _DEFAULT_RESERVE_BYTES) -> SessionWriter:
        """Create the session file with every session-level object, then switch SWMR on.

        The file is built under a temporary name and renamed into place, so ``path`` is either
        absent or a complete empty session. ``reserve_bytes``: the writer ends the session with
        DiskFullError (cleanly, exit status "fail") when less than this is left on the disk or
        under the process's file-size limit, so the end attributes still fit.
        """
        path = Path(path)
        if path.exists() and not overwrite:
            raise BadFileError(f"{path}: exists already; refusing to overwrite a session file")
        if not path.parent.is_dir():
            raise BadFileError(f"{path.parent}: no such directory")
        names = [s.name for s in series]
        for spec in series:
            spec.check()
        if len(set(names)) != len(names):
            raise ConfigError(f"series names repeat: {names}")
        try:
            rig_json = json.dumps(dict(rig), sort_keys=True, allow_nan=True)
            plan_json = json.dumps(dict(plan or {}), sort_keys=True, allow_nan=True)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"rig/plan description is not JSON-serialisable: {exc}") from exc
        t0_ns = time.time_ns() if t0_ns is None else int(t0_ns)
        created_utc = _utc_now()
        tmp = path.with_name(path.name + ".creating")
        writer = cls(path, t0_ns, swmr, reserve_bytes)
        try:
            with h5py.File(tmp, "w", libver=_LIBVER) as f:
                a = f.attrs
                a["format"] = FORMAT
                a["format_version"] = np.int64(FORMAT_VERSION)
                a["created_utc"] = created_utc
                a["t0_ns"] = np.int64(t0_ns)
                a["software"] = SOFTWARE
                a["rig"] = rig_json
                a["plan"] = plan_json
                a["bearing"] = str(bearing)
                a["session_uuid"] = str(uuid.uuid4())
                f.create_group("runs")
                _create_table(f, "events", EVENT_DTYPE, _TABLE_CHUNK)
                g_series = f.create_group("series")
                for spec in series:
                    g = g_series.create_group(spec.name)
                    for key in ("role", "unit", "location", "sensor", "source"):
                        g.attrs[key] = str(getattr(spec, key))
                    for ds_name in ("t_s", "value"):
                        g.create_dataset(ds_name, shape=(0,), maxshape=(None,), dtype="<f8",
                                         chunks=(_SERIES_CHUNK,))
                if can_dbc is not None:
                    g_can = f.create_group("can")
                    _create_table(g_can, "frames", CAN_FRAME_DTYPE, _TABLE_CHUNK)
                    g_can["frames"].attrs["dbc"] = str(can_dbc)
            os.replace(tmp, path)
        except (OSError, RuntimeError) as exc:
            tmp.unlink(missing_ok=True)
            if _is_disk_full(exc):
                raise DiskFullError(f"{path}: disk full while creating the session") from exc
            raise BadFileError(f"{path}: cannot create the session file: {exc}") from exc
        writer._open(enter_swmr=True)
        writer._lay_reserve()
        return writer

    def _lay_reserve(self) -> None:
        """Hold up to 1 MiB of disk for the end of the session while recording: blocks past the
        end of the session file (:class:`_TailReserve`), else a ballast file ``<name>.reserve``
        whose deletion makes room on a disk that fills up suddenly (another process)."""
        if self._reserve_bytes <= 0:
            return
        # the file grows by up to reserve/4 between two checks (see _account): the tail holds
        # that much more than the 1 MiB the end of the session may need
        nbytes = min(self._reserve_bytes, (1 << 20) + self._reserve_bytes // 4)
        try:
            self._tail = _TailReserve.lay(self.path, nbytes)
        except OSError as exc:
            self._fail_and_raise(exc, "reserving space for the end of the session",
                                 healthy=True)
        if self._tail is not None:
            return
        self._ballast = self.path.with_name(self.path.name + ".reserve")
        try:
            with self._ballast.open("wb") as fh:
                fh.write(bytes(min(self._reserve_bytes, 1 << 20)))
                fh.flush()
                os.fsync(fh.fileno())
        except OSError as exc:
            self._ballast.unlink(missing_ok=True)
            self._ballast = None
            self._fail_and_raise(exc, "reserving space for the end of the session",
                                 healthy=True)

    def _drop_ballast(self) -> None:
        """Make the held space available to the end of the session: the ballast file is
        deleted; the tail reserve is already where HDF5 will write, and stays until
        :meth:`_release_tail`."""
        if self._ballast is not None:
            self._ballast.unlink(missing_ok=True)
            self._ballast = None

    def _release_tail(self) -> None:
        """Give back the reserved blocks past the end of the file, once HDF5 has closed it."""
        if self._tail is not None:
            self._tail.release()
            self._tail = None

    # ---- session-level data ---------------------------------------------------------------
    def begin_run(self, kind: str, signals: Sequence[SignalSpec], *, t_start_s: float,
                  t_first_s: float | Mapping[str, float] | None = None, step: int = -1,
                  setpoint_temperature_C: float = math.nan, speed_rpm: float = 0.0,
                  preload_N: float = math.nan, label: str = "",
                  chunk_samples: int | None = None) -> RunWriter:
        """Create ``/runs/run-000N`` with its signals, commit log and events, then enter SWMR.

        ``t_first_s``: session time of sample 0, one value or one per signal (default
        ``t_start_s``). ``chunk_samples``: HDF5 chunk length of the signals (default about
        0.1 s of samples, 4096..65536); data is stored uncompressed (see module docstring).
        """
        self._check_open()
        if self._run is not None:
            raise ConfigError(f"{self.path}: run {self._run.run_id} is still open; end it first")
        _check_choice(kind, RUN_KINDS, "run kind")
        if not signals:
            raise ConfigError("a run needs at least one signal")
        names = [s.name for s in signals]
        if len(set(names)) != len(names):
            raise ConfigError(f"signal names repeat: {names}")
        for spec in signals:
            spec.check()
        if isinstance(t_first_s, Mapping):
            missing = set(names) - set(t_first_s)
            if missing:
                raise ConfigError(f"t_first_s has no value for signals {sorted(missing)}")
            firsts = {n: float(t_first_s[n]) for n in names}
        else:
            first = float(t_start_s if t_first_s is None else t_first_s)
            firsts = {n: first for n in names}
        run_id = f"run-{self._n_runs + 1:04d}"
        self._leave_swmr()
        try:
            f = self._file
            g = f["runs"].create_group(run_id)
            ga = g.attrs
            ga["kind"] = kind
            ga["t_start_s"] = np.float64(t_start_s)
            ga["t_end_s"] = np.float64(math.nan)    # known when the run ends
            ga["step"] = np.int64(step)
            ga["setpoint_temperature_C"] = np.float64(setpoint_temperature_C)
            ga["speed_rpm"] = np.float64(speed_rpm)
            ga["preload_N"] = np.float64(preload_N)
            ga["label"] = str(label)
            g_sig = g.create_group("signals")
            for spec in signals:
                chunk = chunk_samples or _default_chunk(spec.sample_rate_Hz)
                ds = g_sig.create_dataset(spec.name, shape=(0,), maxshape=(None,),
                                          dtype=np.dtype(spec.dtype).newbyteorder("<"),
                                          chunks=(int(chunk),))
                for fld in fields(SignalSpec):
                    if fld.name in ("name", "dtype"):
                        continue
                    value = getattr(spec, fld.name)
                    ds.attrs[fld.name] = np.float64(value) if isinstance(value, float | int) \
                        else str(value)
                ds.attrs["t_first_s"] = np.float64(firsts[spec.name])
            _create_table(g, "commits", COMMIT_DTYPE, _COMMIT_CHUNK)
            _create_table(g, "events", EVENT_DTYPE, _TABLE_CHUNK)
            f.flush()
        except (OSError, RuntimeError) as exc:
            self._fail_and_raise(exc, "creating run " + run_id)
        self._n_runs += 1
        self._enter_swmr()
        self._run = RunWriter(self, run_id, list(signals), firsts, t_start_s)
        self._run._bind(self._file)
        return self._run

    def append_series(self, name: str, t_s: Any, value: Any) -> None:
        """Append samples to ``/series/<name>``; ``t_s`` must not decrease."""
        self._check_open()
        if name not in self._series:
            raise ConfigError(f"{self.path}: no series {name!r}; declared: {sorted(self._series)}")
        t = np.atleast_1d(np.asarray(t_s, dtype="<f8"))
        v = np.atleast_1d(np.asarray(value, dtype="<f8"))
        if t.ndim != 1 or t.shape != v.shape:
            raise ConfigError(f"series {name!r}: t_s and value must be 1-D of equal length, "
                              f"got {t.shape} and {v.shape}")
        if t.size == 0:
            return
        last = self._series_last_t.get(name, -math.inf)
        if not (np.all(np.isfinite(t)) and t[0] >= last and np.all(np.diff(t) >= 0)):
            raise ConfigError(f"series {name!r}: t_s must be finite and non-decreasing "
                              f"(last stored {last}, got {t[:3]}...)")
        ds_t, ds_v = self._series[name]
        self._enter_swmr()
        try:
            n = ds_t.shape[0]
            ds_v.resize((n + t.size,))
            ds_v[n:] = v
            ds_t.resize((n + t.size,))
            ds_t[n:] = t
            self._flush(16 * t.size)
        except (OSError, RuntimeError) as exc:
            self._fail_and_raise(exc, f"appending to series {name!r}")
        self._series_last_t[name] = float(t[-1])

    def append_event(self, t_s: float, kind: str, *, channel: str = "", value: float = math.nan,
                     note: str = "") -> None:
        """Append a session-level event to ``/events`` (strings truncated to their fields)."""
        self._check_open()
        self._append_rows(self._events, _event_row(t_s, kind, channel, value, note), "/events")

    def append_can_frames(self, frames: np.ndarray) -> None:
        """Append raw CAN frames (a structured array with the fields of SCHEMA 1.7)."""
        self._check_open()
        if self._can is None:
            raise ConfigError(f"{self.path}: no /can/frames; pass can_dbc= to create()")
        frames = np.asarray(frames)
        if frames.dtype.names is None or set(frames.dtype.names) != set(CAN_FRAME_DTYPE.names):
            raise ConfigError(f"CAN frames need the fields {CAN_FRAME_DTYPE.names}, "
                              f"got {frames.dtype.names}")
        rows = np.zeros(frames.shape[0], CAN_FRAME_DTYPE)
        for key in CAN_FRAME_DTYPE.names:
            rows[key] = frames[key]
        self._append_rows(self._can, rows, "/can/frames")

    def write_truth(self, run_id: str, attrs: Mapping[str, float]) -> None:
        """Write ``/truth/runs/<run_id>`` (simulator only); only between runs."""
        self._check_open()
        if self._run is not None:
            raise ConfigError("write_truth is only possible between runs (SWMR forbids new "
                              f"attributes); {self._run.run_id} is open")
        if run_id not in self._file["runs"]:
            raise ConfigError(f"{self.path}: no run {run_id!r} to write the truth of")
        self._leave_swmr()
        try:
            g = self._file.require_group("truth").require_group("runs").require_group(run_id)
            for key, value in attrs.items():
                g.attrs[str(key)] = np.float64(value)
            self._file.flush()
        except (OSError, RuntimeError) as exc:
            self._fail_and_raise(exc, f"writing the truth of {run_id}")
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"truth of {run_id}: values must be numbers: {exc}") from exc

    def close(self, exit_status: str = "success", reason: str = "") -> None:
        """End an open run (with the same status), write ``exit_status``/``reason``, close."""
        if self._closed:
            return
        _check_choice(exit_status, EXIT_STATUSES, "exit_status")
        self._drop_ballast()
        if self._run is not None:
            self._run.end(t_end_s=self._run.t_data_end_s(), exit_status=exit_status,
                          reason=reason or "session closed while the run was open")
        self._leave_swmr()
        try:
            self._file.attrs["exit_status"] = exit_status
            if reason or exit_status != "success":
                self._file.attrs["reason"] = _limit(reason or exit_status, 1000)
            self._file.close()
        except (OSError, RuntimeError) as exc:
            self._fail_and_raise(exc, "closing the session")
        self._file = None
        self._closed = True
        self._release_tail()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._closed:
            return
        if exc_type is None:
            self.close("success")
        elif issubclass(exc_type, KeyboardInterrupt):
            self.close("abort", "interrupted by the operator")
        else:
            self.close("fail", f"{exc_type.__name__}: {exc}")

    # ---- file handling ----------------------------------------------------------------------
    def _open(self, *, enter_swmr: bool) -> None:
        self._file = h5py.File(self.path, "r+", libver=_LIBVER, locking=False)
        self._in_swmr = False
        self._bind(self._file)
        if enter_swmr:
            self._enter_swmr()

    def _bind(self, f: h5py.File) -> None:
        """Cache the dataset handles (looking datasets up per append costs more than the write)."""
        self._events = f["events"]
        self._can = f["can/frames"] if "can" in f and "frames" in f["can"] else None
        self._series = {name: (g["t_s"], g["value"]) for name, g in f["series"].items()}
        self._n_runs = len(f["runs"])
        if self._run is not None:
            self._run._bind(f)

    def _enter_swmr(self) -> None:
        """Switch SWMR on (once the objects exist): before any data is written."""
        if self._swmr and not self._in_swmr:
            try:
                self._file.swmr_mode = True
            except (OSError, RuntimeError, ValueError) as exc:
                self._fail_and_raise(exc, "switching SWMR on")
            self._in_swmr = True

    def _leave_swmr(self) -> None:
        """SWMR cannot be switched off in place: close the file and reopen it for writing."""
        if not self._in_swmr:
            return
        try:
            self._file.close()
            self._open(enter_swmr=False)
        except (OSError, RuntimeError) as exc:
            self._fail_and_raise(exc, "reopening the file between runs")

    def _check_open(self) -> None:
        if self._closed or self._file is None:
            raise RigError(f"{self.path}: the session writer is closed")

    def _append_rows(self, ds: h5py.Dataset, rows: np.ndarray, where: str) -> None:
        self._enter_swmr()
        try:
            n = ds.shape[0]
            ds.resize((n + rows.shape[0],))
            ds[n:] = rows
            self._flush(rows.nbytes)
        except (OSError, RuntimeError) as exc:
            self._fail_and_raise(exc, f"appending to {where}")

    def _flush(self, n_bytes: int) -> None:
        """Flush, then (every so often) check the space left. Call it only once the writer's
        own state is up to date: a failing check closes the session."""
        self._file.flush()
        self._account(n_bytes)

    def _account(self, n_bytes: int) -> None:
        self._bytes_since_check += n_bytes
        if self._bytes_since_check * 4 >= self._reserve_bytes or \
                time.monotonic() - self._last_space_check > 0.5:
            self._check_space()

    def _check_space(self) -> None:
        """Stop cleanly while the end attributes still fit (disk or RLIMIT_FSIZE)."""
        self._bytes_since_check = 0
        self._last_space_check = time.monotonic()
        if self._reserve_bytes <= 0:
            return
        left = _bytes_left(self.path)
        if left < self._reserve_bytes:
            exc = OSError(errno.ENOSPC, f"only {left} bytes left for {self.path} "
                                        f"(reserve {self._reserve_bytes})")
            self._fail_and_raise(exc, "checking the free space", healthy=True)
        if self._tail is not None:
            try:      # the file grew into its reserve: hold as much past its new end again
                self._tail.top_up()
            except OSError as exc:
                self._fail_and_raise(exc, "keeping space for the end of the session",
                                     healthy=True)

    def _fail_and_raise(self, exc: BaseException, doing: str, *, healthy: bool = False) -> None:
        """A write failed: on a full disk, close with "fail" as far as possible, then raise.

        ``healthy``: the HDF5 handle is still sound (the reserve check stopped the session
        before the disk was full), so the session is closed the ordinary way.
        """
        if not _is_disk_full(exc):
            raise RigError(f"{self.path}: HDF5 error while {doing}: {_one_line(exc)}") from exc
        message = f"{self.path}: disk full while {doing} ({_one_line(exc)}); session ended " \
                  "with exit status 'fail', everything committed is readable"
        if self._failing:          # a failure while closing after a failure: give up here
            raise DiskFullError(message) from exc
        self._failing = True
        self._drop_ballast()       # room for the end attributes, before anything is written
        if healthy:
            try:
                self.close("fail", message)
            except RigError:
                self._abandon("fail", message)
        else:
            self._abandon("fail", message)
        raise DiskFullError(message) from exc

    def _abandon(self, exit_status: str, reason: str) -> None:
        """Best effort after a failed write: drop the handle, reopen, write the end status.

        A handle whose flush failed can neither be closed (HDF5 keeps it open, still dirty,
        and crashes at exit) nor be trusted to write, so its file descriptor is pointed at
        /dev/null first: whatever it still flushes goes nowhere and the file on disk stays as
        the failure left it. Then the superblock is fixed (flags, end of file) and a fresh handle
        writes the end attributes. Nothing here may raise: the committed data is on disk
        whatever happens; what cannot be written is left to :func:`repair`.
        """
        run, self._run = self._run, None
        self._closed = True
        if self._file is not None:
            _discard(self._file, self.path)
        self._file = None
        self._drop_ballast()
        try:
            self._write_end_after_failure(run, exit_status, reason)
        finally:
            self._release_tail()

    def _write_end_after_failure(self, run, exit_status: str, reason: str) -> None:
        """The part of :meth:`_abandon` after the handle is gone (nothing here raises)."""
        try:
            superblock.clear_status_flags(self.path)
            superblock.fix_end_of_file(self.path)
            room = _bytes_left(self.path) + (self._tail.held() if self._tail else 0)
            if room < _END_ATTRS_ROOM:
                return   # a flush failing half-way outside SWMR would corrupt what is there
            f = h5py.File(self.path, "r+", libver=_LIBVER, locking=False)
        except Exception:  # noqa: BLE001 -- see _abandon's docstring
            return
        try:
            if run is not None and run.run_id in f["runs"]:
                g = f["runs"][run.run_id]
                _truncate_run_to_commits(g)
                g.attrs["t_end_s"] = np.float64(_run_data_end_s(g))
                g.attrs["exit_status"] = exit_status
                g.attrs["reason"] = _limit(reason, 1000)
            f.attrs["exit_status"] = exit_status
            f.attrs["reason"] = _limit(reason, 1000)
            f.close()
        except Exception:  # noqa: BLE001 -- see _abandon's docstring
            _discard(f, self.path)
            try:   # the failed attempt wrote nothing but the "open for write" flag: take it back
                superblock.clear_status_flags(self.path)
            except Exception:  # noqa: BLE001, S110 -- see _abandon's docstring
                pass


class RunWriter:
    """Appends blocks to the signals of one run; made by :meth:`SessionWriter.begin_run`."""

    def __init__(self, session: SessionWriter, run_id: str, specs: list[SignalSpec],
                 firsts: dict[str, float], t_start_s: float) -> None:
        self.run_id = run_id
        self.t_start_s = float(t_start_s)
        self._session = session
        self._specs = {s.name: s for s in specs}
        self._dtypes = {s.name: np.dtype(s.dtype) for s in specs}
        self._firsts = firsts
        self._lengths = {s.name: 0 for s in specs}     # committed samples per signal
        self._n_commits = 0
        self._ended = False
        self._signals: dict[str, h5py.Dataset] = {}
        self._commits: h5py.Dataset | None = None
        self._events: h5py.Dataset | None = None

    def _bind(self, f: h5py.File) -> None:
        g = f["runs"][self.run_id]
        self._signals = {name: g["signals"][name] for name in self._specs}
        self._commits = g["commits"]
        self._events = g["events"]

    @property
    def lengths(self) -> dict[str, int]:
        """Committed samples per signal."""
        return dict(self._lengths)

    def t_data_end_s(self) -> float:
        """Session time just after the last committed sample of any signal."""
        ends = [self._firsts[n] + self._lengths[n] / self._specs[n].sample_rate_Hz
                for n in self._specs if self._lengths[n]]
        return max(ends) if ends else self.t_start_s

    def append(self, name: str, samples: Any, *, flags: int = 0,
               host_time_ns: int | None = None) -> int:
        """Write one block, flush, then commit it; return the block's first sample index."""
        return self.append_many({name: samples}, flags=flags, host_time_ns=host_time_ns)[name]

    def append_many(self, blocks: Mapping[str, Any], *, flags: Mapping[str, int] | int = 0,
                    host_time_ns: int | None = None) -> dict[str, int]:
        """Write a block to each named signal, flush once, then commit them all and flush.

        ``flags``: FLAG_* bits, one int for all blocks or one per signal. Returns the first
        sample index of each block. Empty blocks are skipped (no commit row).
        """
        self._check_writable()
        host_time_ns = time.time_ns() if host_time_ns is None else int(host_time_ns)
        arrays = {}
        for name, samples in blocks.items():
            if name not in self._specs:
                raise ConfigError(f"{self.run_id}: no signal {name!r}; "
                                  f"signals: {sorted(self._specs)}")
            arr = np.asarray(samples, dtype=self._dtypes[name])
            if arr.ndim != 1:
                raise ConfigError(f"{self.run_id}/{name}: a block must be 1-D, got shape "
                                  f"{arr.shape}")
            arrays[name] = arr
        firsts = {name: self._lengths[name] for name in arrays}
        todo = [name for name, arr in arrays.items() if arr.size]
        if not todo:
            return firsts
        rows = np.zeros(len(todo), COMMIT_DTYPE)
        n_bytes = 0
        try:
            for i, name in enumerate(todo):
                arr, start = arrays[name], firsts[name]
                ds = self._signals[name]
                ds.resize((start + arr.size,))
                ds[start:start + arr.size] = arr
                block_flags = flags.get(name, 0) if isinstance(flags, Mapping) else flags
                rows[i] = (name.encode(), start, arr.size, host_time_ns, int(block_flags))
                n_bytes += arr.nbytes
            self._session._file.flush()   # the data is on disk before its commit rows
            k = self._n_commits
            self._commits.resize((k + rows.size,))
            self._commits[k:] = rows
            self._session._file.flush()
        except (OSError, RuntimeError) as exc:
            self._session._fail_and_raise(exc, f"appending to run {self.run_id}")
        self._n_commits += rows.size
        for name in todo:
            self._lengths[name] += arrays[name].size
        self._session._account(n_bytes + rows.nbytes)
        return firsts

    def append_event(self, t_s: float, kind: str, *, channel: str = "", value: float = math.nan,
                     note: str = "") -> None:
        """Append an event to this run's ``events`` table (strings truncated to their fields)."""
        self._check_writable()
        self._session._append_rows(self._events, _event_row(t_s, kind, channel, value, note),
                                   f"/runs/{self.run_id}/events")

    def end(self, *, t_end_s: float, exit_status: str = "success", reason: str = "") -> None:
        """Leave SWMR, cut the signals to the commit log, write ``t_end_s``/``exit_status``/
        ``reason``. SWMR is switched on again by the session's next write."""
        self._check_writable()
        _check_choice(exit_status, EXIT_STATUSES, "exit_status")
        s = self._session
        s._leave_swmr()
        try:
            g = s._file["runs"][self.run_id]
            _truncate_run_to_commits(g)   # a block that failed or was interrupted mid-write
            g.attrs["t_end_s"] = np.float64(t_end_s)
            g.attrs["exit_status"] = exit_status
            if reason or exit_status != "success":
                g.attrs["reason"] = _limit(reason or exit_status, 1000)
            s._file.flush()
        except (OSError, RuntimeError) as exc:
            s._fail_and_raise(exc, f"ending run {self.run_id}")
        self._ended = True
        s._run = None   # SWMR comes back with the next write: the truth or the next run
                        # usually follow at once, and each switch costs a close and reopen

    def _check_writable(self) -> None:
        self._session._check_open()
        if self._ended:
            raise RigError(f"{self._session.path}: run {self.run_id} has ended")


# =============================================================================================
# Reading
# =============================================================================================

def open_session(path: str | os.PathLike, *, follow: bool = False) -> Session:
    """Open a session file for reading (a context manager).

    ``follow=True`` opens with ``swmr=True`` so a file being recorded can be read, and
    :meth:`Session.refresh` shows what was committed since. A crashed recorder's file (status
    flags still set) is read all the same, read-only and without writing a byte, with a warning
    advising ``rig repair`` (see :meth:`Session._open_file`).
    Raises BadFileError for a missing path, a directory, a non-HDF5 or truncated file, an HDF5
    file that is not a rig session, and a format_version above 1.
    """
    return Session(Path(path), follow)


class Session:
    """A session file opened for reading; see :func:`open_session`."""

    def __init__(self, path: Path, follow: bool) -> None:
        self.path = path
        self.follow = follow
        self.attrs: dict[str, Any] = {}
        self.warnings: list[str] = []
        self._file: h5py.File | None = None
        self._generation = 0
        self._runs: dict[str, Run] = {}
        self._open_warning = ""
        self._view: superblock.ClearedView | None = None
        self._fd: int | None = None      # the file's own descriptor, for _ChunkReader
        self._fd_lock = threading.Lock()  # signals are read from several threads
        self._file = self._open_file()
        try:
            self._load()
        except (OSError, RuntimeError, KeyError, ValueError) as exc:
            self.close()
            raise BadFileError(f"{path}: damaged session file, cannot read it: {_one_line(exc)}"
                               + ("; run `rig repair` on it" if self._open_warning else "")
                               ) from exc

    # ---- opening ------------------------------------------------------------------------------
    def _open_file(self) -> h5py.File:
        """Open for reading; a file its writer never closed is opened read-only all the same.

        HDF5 refuses a normal open while the superblock says a writer has the file. A SWMR
        writer (recording now, or killed while recording) still allows a SWMR read; a writer
        stopped outside SWMR (between runs) allows nothing, and the file is then read through a
        view whose superblock copy has the flags cleared -- without writing a byte.
        """
        _check_path(self.path)
        if self.follow:
            return _open_h5(self.path, swmr=True)
        try:
            return _open_h5(self.path, swmr=False)
        except _StillOpenForWrite:
            pass
        except BadFileError:
            if not _status_flags(self.path):
                raise
        self._open_warning = (f"{self.path} was not closed (a recorder is writing it, or died "
                              "while writing it): opened read-only; if no recorder is running, "
                              "run `rig repair` on it")
        try:
            return _open_retrying(self.path)
        except BadFileError:
            self._view = superblock.cleared_view(self.path)
            try:
                return h5py.File(self._view, "r")
            except (OSError, RuntimeError) as exc:
                self._view.close()
                raise BadFileError(f"{self.path}: damaged, and its writer never closed it: "
                                   f"{_one_line(exc)}; run `rig repair {self.path}`") from exc

    def _load(self) -> None:
        f = self._file
        self.attrs = _session_attrs(self.path, f)
        warnings = [self._open_warning] if self._open_warning else []
        status = self.attrs.get("exit_status")
        if status is None:
            warnings.append("session has no exit_status: the recorder died (or is still "
                            "recording); `rig repair` marks a dead recording 'fail'")
        elif status != "success":
            warnings.append(f"session ended with exit_status {status!r}: "
                            f"{self.attrs.get('reason', '')}")
        run_ids = sorted(f["runs"].keys()) if "runs" in f else []
        for run_id in run_ids:
            if run_id not in self._runs:
                self._runs[run_id] = Run(self, run_id)
        self._run_ids = run_ids
        for run_id in run_ids:
            run = self._runs[run_id]
            run._reload()
            warnings += run._warnings
        self.warnings = warnings

    def refresh(self, retry_s: float = 0.5) -> bool:
        """Follow mode: reopen the file and see newly committed data, runs and attributes.

        The old handle is closed first: HDF5 shares one open file (and its metadata cache) per
        process, so opening the file again beside it would show the stale view. Returns False
        when the file could not be reopened within ``retry_s`` (e.g. the recorder is switching
        between runs): the view is then unavailable until a later refresh() succeeds.
        """
        self.close()
        self._generation += 1
        deadline = time.monotonic() + retry_s
        while True:
            try:
                self._file = _open_h5(self.path, swmr=True)
                self._load()
                return True
            except (OSError, RuntimeError, KeyError, BadFileError, _StillOpenForWrite):
                self.close()
                if time.monotonic() > deadline:
                    return False
                time.sleep(0.01)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
        if self._view is not None:
            self._view.close()
            self._view = None
        with self._fd_lock:
            if self._fd is not None:
                os.close(self._fd)
                self._fd = None

    def _raw_descriptor(self) -> int | None:
        """A read-only descriptor of the file for :class:`_ChunkReader`, or None where raw
        reads cannot stand in for HDF5's: a file read through a view (its writer never closed
        it), a user block (chunk addresses relative to it), no ``os.preadv`` (Windows)."""
        with self._fd_lock:
            if self._fd is None:
                f = self._h5()
                if (self._view is not None or not hasattr(os, "preadv") or f.driver != "sec2"
                        or f.userblock_size != 0):
                    return None
                try:
                    self._fd = os.open(self.path, os.O_RDONLY)
                except OSError:
                    return None
            return self._fd

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- content ------------------------------------------------------------------------------
    @property
    def run_ids(self) -> list[str]:
        return list(self._run_ids)

    @property
    def runs(self) -> list[Run]:
        return [self._runs[r] for r in self._run_ids]

    def run(self, run_id: str) -> Run:
        if run_id not in self._run_ids:
            raise ConfigError(f"{self.path}: no run {run_id!r}; runs: {self._run_ids}")
        return self._runs[run_id]

    @property
    def series_names(self) -> list[str]:
        return sorted(self._h5()["series"].keys()) if "series" in self._h5() else []

    def series_arrays(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """``(t_s, value)`` of a series; cut to the shorter of the two (a crash between them)."""
        g = self._series_group(name)
        t, v = g["t_s"][()], g["value"][()]
        n = min(t.size, v.size)
        return t[:n].astype(np.float64), v[:n].astype(np.float64)

    def series(self, name: str) -> pd.DataFrame:
        """A series as a DataFrame (columns ``t_s``, ``value``; its attributes in ``df.attrs``)."""
        import pandas as pd
        t, v = self.series_arrays(name)
        df = pd.DataFrame({"t_s": t, "value": v})
        df.attrs.update(_decode_attrs(self._series_group(name).attrs))
        df.attrs["name"] = name
        return df

    def series_attrs(self, name: str) -> dict[str, Any]:
        return _decode_attrs(self._series_group(name).attrs)

    def series_by_role(self, role: str) -> list[str]:
        return [n for n in self.series_names
                if _as_str(self._h5()["series"][n].attrs.get("role")) == role]

    def events(self) -> pd.DataFrame:
        """Session-level events (``/events``): t_s, kind, channel, value, note."""
        return _events_frame(self.events_array())

    def events_array(self) -> np.ndarray:
        """Session-level events as the structured array on disk (EVENT_DTYPE, bytes fields)."""
        return _rows(self._h5().get("events", None), EVENT_DTYPE)

    def can_frames(self) -> np.ndarray:
        if "can" in self._h5() and "frames" in self._h5()["can"]:
            return self._h5()["can"]["frames"][()]
        return np.zeros(0, CAN_FRAME_DTYPE)

    @property
    def can_dbc(self) -> str | None:
        if "can" in self._h5() and "frames" in self._h5()["can"]:
            return _as_str(self._h5()["can"]["frames"].attrs.get("dbc"))
        return None

    def truth(self, run_id: str) -> dict[str, float | list | str] | None:
        """``/truth/runs/<run_id>`` (simulated sessions; for tests, never for analysis).

        SCHEMA 1.8's attributes are scalars (floats here); the simulator may add array-valued
        ones (e.g. the indices of its double hits), returned as lists.
        """
        path = f"truth/runs/{run_id}"
        if path not in self._h5():
            return None
        return {k: _truth_value(v) for k, v in self._h5()[path].attrs.items()}

    def _series_group(self, name: str) -> h5py.Group:
        if "series" not in self._h5() or name not in self._h5()["series"]:
            raise ConfigError(f"{self.path}: no series {name!r}; series: {self.series_names}")
        return self._h5()["series"][name]

    def _h5(self) -> h5py.File:
        if self._file is None:
            raise RigError(f"{self.path}: the session is closed (or unavailable after a failed "
                           "refresh(); call refresh() again)")
        return self._file


class Run:
    """One run of a session: its attributes, its signals (lazy views), events and commit log."""

    def __init__(self, session: Session, run_id: str) -> None:
        self.session = session
        self.run_id = run_id
        self.signals: dict[str, Signal] = {}
        self._commit_parts: list[np.ndarray] = []  # rows read so far (rows never change)
        self._n_rows = 0
        self._ends: dict[str, int] = {}             # end of the last committed block per signal
        self._flag_rows: dict[str, list[np.ndarray]] = {}
        self._warnings: list[str] = []
        self.attrs: dict[str, Any] = {}

    def _group(self) -> h5py.Group:
        return self.session._h5()["runs"][self.run_id]

    def _reload(self) -> None:
        """Read the attributes and any new commit rows (before any signal dataset is opened,
        so a SWMR reader never knows of a commit whose data it cannot see)."""
        g = self._group()
        self.attrs = _decode_attrs(g.attrs)
        self._warnings = []
        self._read_new_commits(g)
        names = list(g["signals"].keys()) if "signals" in g else []
        for name in names:
            if name not in self.signals:
                self.signals[name] = Signal(self, name)
            self.signals[name]._reset()
        status = self.attrs.get("exit_status")
        if status is None:
            self._warnings.append(f"{self.run_id} has no exit_status: it never ended cleanly")
        elif status != "success":
            self._warnings.append(f"{self.run_id} ended with exit_status {status!r}: "
                                  f"{self.attrs.get('reason', '')}")
        unknown = sorted(set(self._ends) - set(names))
        if unknown:
            self._warnings.append(f"{self.run_id}/commits names unknown signals {unknown}")
        if not self.session.follow or status is not None:
            for name in names:
                stored, committed = g["signals"][name].shape[0], self._ends.get(name, 0)
                if stored > committed:
                    self._warnings.append(
                        f"{self.run_id}/signals/{name}: {stored - committed} samples beyond the "
                        "commit log are not data and are not returned (`rig repair` removes them)")
                elif stored < committed:
                    self._warnings.append(
                        f"{self.run_id}/signals/{name}: commit log claims {committed} samples "
                        f"but only {stored} are stored")

    def _read_new_commits(self, g: h5py.Group) -> None:
        if "commits" not in g:
            return
        ds = g["commits"]
        n = ds.shape[0]
        if n <= self._n_rows:
            return
        rows = ds[self._n_rows:n]
        if rows.dtype != COMMIT_DTYPE:
            rows = rows.astype(COMMIT_DTYPE)
        self._commit_parts.append(rows)
        self._n_rows = n
        for name, end in _ends_of(rows).items():
            if name:   # an all-zero phantom row names no signal
                self._ends[name] = max(self._ends.get(name, 0), end)
                mine = rows[rows["signal"] == name.encode()]
                self._flag_rows.setdefault(name, []).append(
                    mine[["first_sample", "n_samples", "flags"]])

    # ---- attributes -----------------------------------------------------------------------------
    @property
    def kind(self) -> str:
        return self.attrs.get("kind", "")

    @property
    def t_start_s(self) -> float:
        return float(self.attrs.get("t_start_s", math.nan))

    @property
    def t_end_s(self) -> float:
        """The run's end; while it is being recorded (or after a crash) the end of its data."""
        t_end = float(self.attrs.get("t_end_s", math.nan))
        if math.isfinite(t_end):
            return t_end
        ends = [s.t_first_s + len(s) / s.sample_rate_Hz for s in self.signals.values() if len(s)]
        return max(ends) if ends else self.t_start_s

    @property
    def step(self) -> int:
        return int(self.attrs.get("step", -1))

    @property
    def setpoint_temperature_C(self) -> float:
        return float(self.attrs.get("setpoint_temperature_C", math.nan))

    @property
    def speed_rpm(self) -> float:
        return float(self.attrs.get("speed_rpm", 0.0))

    @property
    def preload_N(self) -> float:
        return float(self.attrs.get("preload_N", math.nan))

    @property
    def label(self) -> str:
        return self.attrs.get("label", "")

    @property
    def exit_status(self) -> str | None:
        return self.attrs.get("exit_status")

    @property
    def reason(self) -> str:
        return self.attrs.get("reason", "")

    # ---- content ------------------------------------------------------------------------------
    def signals_by_role(self, role: str) -> list[Signal]:
        return [s for s in self.signals.values() if s.role == role]

    def events(self) -> pd.DataFrame:
        """This run's events: t_s, kind, channel, value, note (text decoded)."""
        return _events_frame(self.events_array())

    def events_array(self) -> np.ndarray:
        """This run's events as the structured array on disk (EVENT_DTYPE)."""
        return _rows(self._group().get("events", None), EVENT_DTYPE)

    def commits(self) -> np.ndarray:
        """The commit log rows read so far (structured array of COMMIT_DTYPE)."""
        if not self._commit_parts:
            return np.zeros(0, COMMIT_DTYPE)
        if len(self._commit_parts) > 1:
            self._commit_parts = [np.concatenate(self._commit_parts)]
        return self._commit_parts[0].copy()

    def committed_length(self, name: str) -> int:
        return self._ends.get(name, 0)

    def _flags_in(self, name: str, a: int, b: int) -> int:
        parts = self._flag_rows.get(name)
        if not parts:
            return 0
        if len(parts) > 1:
            parts[:] = [np.concatenate(parts)]
        rows = parts[0]
        first = rows["first_sample"].astype(np.int64)
        end = first + rows["n_samples"].astype(np.int64)
        hit = rows["flags"][(first < b) & (end > a)]
        return int(np.bitwise_or.reduce(hit)) if hit.size else 0

    def __repr__(self) -> str:
        return f"Run({self.run_id!r}, kind={self.kind!r}, signals={list(self.signals)})"


class Signal:
    """A lazy view of one signal: nothing is read until sliced; never an uncommitted sample."""

    def __init__(self, run: Run, name: str) -> None:
        self.run = run
        self.name = name
        self._ds: h5py.Dataset | None = None
        self._bulk: h5py.Dataset | None = None
        self._chunks: _ChunkReader | None = None
        self._generation = -1
        self.attrs: dict[str, Any] = {}
        self._length = 0

    def _reset(self) -> None:
        group = self.run._group()["signals"]
        ds = group[self.name]
        self.attrs = _decode_attrs(ds.attrs)
        self._ds = ds
        self._bulk = None
        self._chunks = None
        self._generation = self.run.session._generation
        committed = self.run.committed_length(self.name)
        stored = ds.shape[0]
        if stored < committed and self.run.session.follow:
            ds.refresh()
            stored = ds.shape[0]
        self._length = min(committed, stored)
        self.dtype = ds.dtype

    def _dataset(self) -> h5py.Dataset:
        if self._generation != self.run.session._generation or self._ds is None:
            self._reset()
        self.run.session._h5()
        return self._ds

    # ---- attributes ----------------------------------------------------------------------------
    role = property(lambda self: self.attrs.get("role", ""))
    unit = property(lambda self: self.attrs.get("unit", ""))
    sample_rate_Hz = property(lambda self: float(self.attrs.get("sample_rate_Hz", math.nan)))
    t_first_s = property(lambda self: float(self.attrs.get("t_first_s", math.nan)))
    location = property(lambda self: self.attrs.get("location", ""))
    direction = property(lambda self: self.attrs.get("direction", ""))
    sensor = property(lambda self: self.attrs.get("sensor", ""))
    sensitivity = property(lambda self: float(self.attrs.get("sensitivity", math.nan)))
    sensitivity_unit = property(lambda self: self.attrs.get("sensitivity_unit", ""))
    range_min = property(lambda self: float(self.attrs.get("range_min", -math.inf)))
    range_max = property(lambda self: float(self.attrs.get("range_max", math.inf)))

    @property
    def duration_s(self) -> float:
        return len(self) / self.sample_rate_Hz

    # ---- data ------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return self._length

    def __getitem__(self, key: int | slice) -> np.ndarray | float:
        n = len(self)
        if isinstance(key, slice):
            wanted = range(*key.indices(n))
            if not wanted:
                return np.zeros(0, self._dataset().dtype)
            if wanted.step == 1:   # straight from the chunks where they are raw
                return self._read_into(wanted.start, len(wanted),
                                       np.empty(len(wanted), self._dataset().dtype))
            if wanted.step > 0:
                return self._read(slice(wanted.start, wanted.stop, wanted.step))
            # h5py reads only forward: read the span, then walk it backwards
            return self._read(slice(wanted[-1], wanted[0] + 1))[::-1][::-wanted.step]
        index = int(key)
        if index < 0:
            index += n
        if not 0 <= index < n:
            raise IndexError(f"{self.run.run_id}/{self.name}: index {key} outside the "
                             f"{n} committed samples")
        return self._read(index)

    def _read(self, key: int | slice) -> Any:
        try:
            return self._dataset()[key]
        except (OSError, RuntimeError, KeyError) as exc:
            raise BadFileError(f"{self.run.session.path}: cannot read {self.run.run_id}/"
                               f"signals/{self.name}: {_one_line(exc)}") from exc

    def times(self, a: int = 0, b: int | None = None) -> np.ndarray:
        """Session times ``t_first_s + n / sample_rate_Hz`` of samples ``a..b-1`` (committed)."""
        start, stop, _ = slice(a, b).indices(len(self))
        return self.t_first_s + np.arange(start, max(start, stop)) / self.sample_rate_Hz

    def iter_chunks(self, n_samples: int, *, out: np.ndarray | None = None
                    ) -> Iterator[tuple[int, np.ndarray]]:
        """``(first index, samples)`` in pieces of ``n_samples`` up to the committed end.

        Without ``out`` every piece is a new array. With ``out`` (a writeable, C-contiguous 1-D
        array of at least ``n_samples`` elements; another dtype is converted by HDF5) every piece
        is read into ``out`` and yielded as the view ``out[:m]``: valid until the next piece is
        asked for, and no allocation per piece (a long record read through one buffer causes no
        page faults after the first piece)."""
        if n_samples <= 0:
            raise ConfigError(f"iter_chunks: n_samples must be positive, got {n_samples}")
        if out is not None and not (isinstance(out, np.ndarray) and out.ndim == 1
                                    and out.size >= n_samples and out.flags.c_contiguous
                                    and out.flags.writeable):
            raise ConfigError(f"iter_chunks: out must be a writeable C-contiguous 1-D array of at "
                              f"least {n_samples} elements")
        n = len(self)
        for first in range(0, n, n_samples):
            if out is None:
                yield first, self[first:first + n_samples]
            else:
                yield first, self._read_into(first, min(n_samples, n - first), out)

    def _bulk_dataset(self) -> h5py.Dataset:
        """The dataset opened a second time without a chunk cache, for :meth:`iter_chunks`'s
        reads of many whole chunks in order: HDF5 then reads each chunk straight into the
        caller's buffer instead of into its cache and out again (one copy, not two; measured
        15-20 % less time per sample). Random and small reads keep the cached handle."""
        ds = self._dataset()
        if self._bulk is None or self._bulk.shape[0] < ds.shape[0]:
            dapl = h5py.h5p.create(h5py.h5p.DATASET_ACCESS)
            dapl.set_chunk_cache(0, 0, 1.0)
            self._bulk = h5py.Dataset(h5py.h5d.open(ds.parent.id, self.name.encode(), dapl))
        return self._bulk

    def _read_into(self, first: int, m: int, out: np.ndarray) -> np.ndarray:
        """Samples ``first..first+m-1`` into ``out[:m]``; returns that view. Unfiltered
        chunks in the file's own byte order are read straight from the file
        (:class:`_ChunkReader`); anything else by HDF5's low-level read (no selection objects
        built per call, no chunk cache)."""
        view = out[:m]
        try:
            if self._chunk_reader(out.dtype).read_into(first, view):
                return view
            ds = self._bulk_dataset()
            file_space = ds.id.get_space()
            file_space.select_hyperslab((first,), (m,))
            ds.id.read(h5py.h5s.create_simple((m,)), file_space, view)
        except (OSError, RuntimeError, KeyError) as exc:
            raise BadFileError(f"{self.run.session.path}: cannot read {self.run.run_id}/"
                               f"signals/{self.name}: {_one_line(exc)}") from exc
        return view

    def _chunk_reader(self, dtype: np.dtype) -> _ChunkReader:
        ds = self._dataset()
        if self._chunks is None or self._chunks.dtype != dtype:
            self._chunks = _ChunkReader(ds, self.run.session._raw_descriptor(), dtype)
        return self._chunks

    def flags_in(self, a: int, b: int) -> int:
        """OR of the commit flags of the blocks overlapping samples ``[a, b)``."""
        return self.run._flags_in(self.name, a, b)

    def __repr__(self) -> str:
        return (f"Signal({self.run.run_id}/{self.name}, role={self.role!r}, unit={self.unit!r}, "
                f"{self.sample_rate_Hz:g} Hz, {len(self)} samples)")


# =============================================================================================
# Validation and repair
# =============================================================================================

def validate(path: str | os.PathLike) -> list[str]:
    """Check a session file against SCHEMA.md section 1; every violation, each starting with
    its HDF5 path. ``[]`` means valid. Unreadable files raise BadFileError."""
    path = Path(path)
    with open_session(path) as s:
        try:
            return _problems(s._h5(), bool(s._open_warning))
        except (OSError, RuntimeError, KeyError, ValueError) as exc:
            raise BadFileError(f"{path}: damaged session file, cannot check it: "
                               f"{_one_line(exc)}") from exc


def _problems(f: h5py.File, flags_set: bool) -> list[str]:
    problems: list[str] = []
    if flags_set:
        problems.append("/: superblock status flags set (file open for write or recorder "
                        "died); run `rig repair`")
    problems += _check_file_attrs(f)
    problems += _check_runs(f)
    problems += _check_series(f)
    if "events" in f:
        problems += _check_events(f["events"], "/events")
    else:
        problems.append("/events: missing")
    if "can" in f:
        problems += _check_can(f["can"])
    if "truth" in f:
        problems += _check_truth(f)
    return problems


def repair(path: str | os.PathLike) -> list[str]:
    """Make a crashed session file readable and consistent in place; return what was done.

    1. clear the superblock status flags a dead writer left (what ``h5clear -s`` does);
    2. drop trailing commit rows that name no signal or hold no samples (phantom rows);
    3. truncate every signal to the end of its last committed block;
    4. cut series whose ``t_s`` and ``value`` differ in length to the shorter;
    5. mark runs and the session without exit_status as ``"fail"``, reason
       ``"recorder died; repaired"``; a run's missing ``t_end_s`` becomes the end of its data;
       a ``/truth`` left without its ``runs`` group gets an empty one;
    6. append the list of actions to the file attribute ``repair_log`` (JSON list);
    7. give back the disk blocks the dead writer held past the end of the file (its reserve
       for the end of the session; no byte of the file changes).
    Returns ``[]`` and writes nothing when the file needed nothing. Never run it on a file a
    recorder is still writing.
    """
    path = Path(path)
    open_session(path).close()   # a rig session of a known version? (read-only, crashed or not)
    actions: list[str] = []
    try:
        flags = superblock.clear_status_flags(path)
    except OSError as exc:
        raise BadFileError(f"{path}: cannot read or write the superblock: {exc}") from exc
    if flags:
        actions.append(f"/: cleared superblock status flags 0x{flags:02x} "
                       "(the writer never closed the file)")
        ends = superblock.fix_end_of_file(path)
        if ends:
            actions.append(f"/: the superblock's end of file ({ends[0]} bytes) and the file's "
                           f"size ({ends[1]} bytes) disagreed; made them agree")
    f = _open_h5(path, swmr=False, mode="r+")
    try:
        _session_attrs(path, f)
        for run_id in sorted(f["runs"].keys()) if "runs" in f else []:
            actions += _repair_run(f["runs"][run_id], f"/runs/{run_id}")
        for name, g in (f["series"].items() if "series" in f else []):
            if "t_s" in g and "value" in g and g["t_s"].shape[0] != g["value"].shape[0]:
                n = min(g["t_s"].shape[0], g["value"].shape[0])
                g["t_s"].resize((n,))
                g["value"].resize((n,))
                actions.append(f"/series/{name}: cut t_s and value to {n} samples")
        if "truth" in f and "runs" not in f["truth"]:
            # killed between creating /truth and /truth/runs (write_truth, between runs)
            f["truth"].create_group("runs")
            actions.append("/truth: no runs group (the writer died creating it); created it empty")
        if "exit_status" not in f.attrs:
            f.attrs["exit_status"] = "fail"
            f.attrs["reason"] = REPAIRED_REASON
            actions.append(f"/: no exit_status; set 'fail' ({REPAIRED_REASON})")
        if actions:
            log = json.loads(_as_str(f.attrs.get("repair_log", "[]")) or "[]")
            log.append({"utc": _utc_now(), "software": SOFTWARE, "actions": actions})
            f.attrs["repair_log"] = json.dumps(log)
    except (OSError, RuntimeError, KeyError, ValueError) as exc:
        raise BadFileError(f"{path}: repair failed, the file is damaged beyond the commit log: "
                           f"{_one_line(exc)}") from exc
    finally:
        f.close()
    if flags:
        _release_blocks_past_end(path)   # a killed writer's reserve (no byte of the file changes)
    return actions


def _release_blocks_past_end(path: Path) -> None:
    """Free the disk blocks a file holds past its end (a same-size truncate)."""
    try:
        os.truncate(path, path.stat().st_size)
    except OSError:
        pass   # they stay allocated to the file, nothing else: not worth failing a repair


def _repair_run(g: h5py.Group, where: str) -> list[str]:
    actions = []
    signals = g.get("signals", {})
    if "commits" in g:
        commits = g["commits"]
        rows = commits[()]
        names = {n.encode() for n in signals}
        good = np.isin(rows["signal"], list(names)) & (rows["n_samples"] > 0) if rows.size else \
            np.zeros(0, bool)
        keep = int(np.nonzero(good)[0].max()) + 1 if good.any() else 0
        if keep < rows.size:
            commits.resize((keep,))
            actions.append(f"{where}/commits: dropped {rows.size - keep} trailing rows naming no "
                           "signal or no samples")
    for name, before, after in _truncate_run_to_commits(g):
        actions.append(f"{where}/signals/{name}: truncated from {before} to {after} samples "
                       "(the end of its commit log)")
    if "exit_status" not in g.attrs:
        if not math.isfinite(float(g.attrs.get("t_end_s", math.nan))):
            g.attrs["t_end_s"] = np.float64(_run_data_end_s(g))
        g.attrs["exit_status"] = "fail"
        g.attrs["reason"] = REPAIRED_REASON
        actions.append(f"{where}: no exit_status; set 'fail' ({REPAIRED_REASON}), t_end_s "
                       f"{float(g.attrs['t_end_s']):.6f}")
    return actions


def _commit_ends(g: h5py.Group) -> dict[str, int]:
    return _ends_of(g["commits"][()]) if "commits" in g else {}


def _truncate_run_to_commits(g: h5py.Group) -> list[tuple[str, int, int]]:
    """Resize every signal of run group ``g`` down to its commit log; what was cut."""
    ends = _commit_ends(g)
    cut = []
    for name, ds in (g["signals"].items() if "signals" in g else []):
        committed = ends.get(name, 0)
        if ds.shape[0] > committed:
            cut.append((name, ds.shape[0], committed))
            ds.resize((committed,))
    return cut


def _run_data_end_s(g: h5py.Group) -> float:
    ends = _commit_ends(g)
    times = []
    for name, ds in (g["signals"].items() if "signals" in g else []):
        n = min(ends.get(name, 0), ds.shape[0])
        if n:
            times.append(float(ds.attrs["t_first_s"]) + n / float(ds.attrs["sample_rate_Hz"]))
    return max(times) if times else float(g.attrs.get("t_start_s", math.nan))


# ---- the checks of validate() -------------------------------------------------------------------
def _attr_problems(obj: h5py.HLObject, where: str, spec: Mapping[str, str],
                   optional: Sequence[str] = ()) -> list[str]:
    """Presence and type of attributes; ``spec`` maps name -> "str" | "int" | "float"."""
    out = []
    for key, kind in spec.items():
        if key not in obj.attrs:
            if key not in optional:
                out.append(f"{where}: attribute {key!r} missing")
            continue
        value = obj.attrs[key]
        if not _is_kind(value, kind):
            out.append(f"{where}: attribute {key!r} should be {kind}, got "
                       f"{type(value).__name__} {value!r:.60}")
    return out


def _is_kind(value: Any, kind: str) -> bool:
    if kind == "str":
        return isinstance(value, str | bytes)
    if kind == "int":
        return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)
    return isinstance(value, float | np.floating)


def _check_file_attrs(f: h5py.File) -> list[str]:
    spec = {"format": "str", "format_version": "int", "created_utc": "str", "t0_ns": "int",
            "software": "str", "rig": "str", "plan": "str", "bearing": "str",
            "session_uuid": "str", "exit_status": "str", "reason": "str"}
    out = _attr_problems(f, "/", spec, optional=("exit_status", "reason"))
    a = _decode_attrs(f.attrs)
    if isinstance(a.get("created_utc"), str) and not _CREATED_UTC.match(a["created_utc"]):
        out.append(f"/: created_utc {a['created_utc']!r} is not ISO 8601 "
                   "YYYY-MM-DDTHH:MM:SS.mmmZ")
    for key in ("rig", "plan"):
        if isinstance(a.get(key), str):
            try:
                if not isinstance(json.loads(a[key]), dict):
                    out.append(f"/: attribute {key!r} is JSON but not an object")
            except ValueError:
                out.append(f"/: attribute {key!r} is not valid JSON")
    if isinstance(a.get("session_uuid"), str):
        try:
            uuid.UUID(a["session_uuid"])
        except ValueError:
            out.append(f"/: session_uuid {a['session_uuid']!r} is not a UUID")
    out += _status_problems(a, "/", "the recorder died, or is still recording")
    if isinstance(a.get("format_version"), int) and a["format_version"] != FORMAT_VERSION:
        out.append(f"/: format_version {a['format_version']} is not {FORMAT_VERSION}")
    t0 = f.attrs.get("t0_ns")
    if isinstance(t0, np.integer) and t0.dtype != np.int64:
        out.append(f"/: t0_ns should be int64, got {t0.dtype}")
    return out


def _status_problems(a: Mapping[str, Any], where: str, absent: str) -> list[str]:
    status = a.get("exit_status")
    if status is None:
        return [f"{where}: no exit_status ({absent}); `rig repair` marks it 'fail'"]
    if status not in EXIT_STATUSES:
        return [f"{where}: exit_status {status!r} is not one of {EXIT_STATUSES}"]
    if status != "success" and not a.get("reason"):
        return [f"{where}: exit_status {status!r} without a reason"]
    return []


def _check_runs(f: h5py.File) -> list[str]:
    if "runs" not in f or not isinstance(f["runs"], h5py.Group):
        return ["/runs: missing group"]
    out = []
    previous_start = -math.inf
    for i, run_id in enumerate(sorted(f["runs"].keys()), start=1):
        where = f"/runs/{run_id}"
        if run_id != f"run-{i:04d}":
            out.append(f"{where}: run ids must be run-0001, run-0002, ... in order; "
                       f"expected run-{i:04d}")
        g = f["runs"][run_id]
        if not isinstance(g, h5py.Group):
            out.append(f"{where}: not a group")
            continue
        out += _attr_problems(g, where, {
            "kind": "str", "t_start_s": "float", "t_end_s": "float", "step": "int",
            "setpoint_temperature_C": "float", "speed_rpm": "float", "preload_N": "float",
            "label": "str", "exit_status": "str", "reason": "str"},
            optional=("exit_status", "reason"))
        a = _decode_attrs(g.attrs)
        if "kind" in a and a["kind"] not in RUN_KINDS:
            out.append(f"{where}: kind {a['kind']!r} is not one of {RUN_KINDS}")
        if _is_kind(a.get("step"), "int") and a["step"] < -1:
            out.append(f"{where}: step {a['step']} below -1")
        t_start = a.get("t_start_s")
        if _is_kind(t_start, "float"):
            if not math.isfinite(t_start):
                out.append(f"{where}: t_start_s is not finite")
            elif t_start < previous_start:
                out.append(f"{where}: t_start_s {t_start} before the previous run's "
                           f"{previous_start}")
            else:
                previous_start = t_start
        t_end = a.get("t_end_s")
        if ("exit_status" in a and _is_kind(t_end, "float") and _is_kind(t_start, "float")
                and (not math.isfinite(t_end) or t_end < t_start)):
            out.append(f"{where}: t_end_s {t_end} is not a finite time after t_start_s")
        out += _status_problems(a, where, "the run never ended cleanly")
        out += _check_run_content(g, where)
    return out


def _check_run_content(g: h5py.Group, where: str) -> list[str]:
    out = []
    for key in ("signals", "commits", "events"):
        if key not in g:
            out.append(f"{where}/{key}: missing")
    if "commits" in g:
        out += _check_table(g["commits"], f"{where}/commits", COMMIT_DTYPE)
    if "events" in g:
        out += _check_events(g["events"], f"{where}/events")
    if "signals" not in g:
        return out
    signals = g["signals"]
    rows = g["commits"][()] if "commits" in g and g["commits"].dtype == COMMIT_DTYPE else None
    ends: dict[str, int] = {}
    if rows is not None:
        out += _check_commit_rows(rows, set(signals), where)
        ends = _ends_of(rows)
    for name, ds in signals.items():
        swhere = f"{where}/signals/{name}"
        if not isinstance(ds, h5py.Dataset):
            out.append(f"{swhere}: not a dataset")
            continue
        if ds.ndim != 1:
            out.append(f"{swhere}: must be 1-D, has shape {ds.shape}")
        if ds.dtype not in (np.dtype("<f4"), np.dtype("<f8"), np.dtype(">f4"), np.dtype(">f8")):
            out.append(f"{swhere}: dtype {ds.dtype} is not float32 or float64")
        if ds.chunks is None:
            out.append(f"{swhere}: not chunked")
        if ds.maxshape != (None,):
            out.append(f"{swhere}: maxshape {ds.maxshape} is not (None,)")
        out += _attr_problems(ds, swhere, {
            "role": "str", "unit": "str", "sample_rate_Hz": "float", "t_first_s": "float",
            "location": "str", "direction": "str", "sensor": "str", "sensitivity": "float",
            "sensitivity_unit": "str", "range_min": "float", "range_max": "float"})
        a = _decode_attrs(ds.attrs)
        out += _choice_problems(a, swhere, {"role": ROLES, "unit": UNITS,
                                            "direction": DIRECTIONS})
        rate = a.get("sample_rate_Hz")
        if _is_kind(rate, "float") and not (math.isfinite(rate) and rate > 0):
            out.append(f"{swhere}: sample_rate_Hz {rate} is not a positive number")
        if _is_kind(a.get("t_first_s"), "float") and not math.isfinite(a["t_first_s"]):
            out.append(f"{swhere}: t_first_s is not finite")
        lo, hi = a.get("range_min"), a.get("range_max")
        if _is_kind(lo, "float") and _is_kind(hi, "float") and not lo < hi:
            out.append(f"{swhere}: range_min {lo} is not below range_max {hi}")
        if rows is not None:
            committed = ends.get(name, 0)
            if ds.shape and ds.shape[0] > committed:
                out.append(f"{swhere}: {ds.shape[0]} samples stored but the commit log ends at "
                           f"{committed} (uncommitted data; `rig repair` truncates it)")
            elif ds.shape and ds.shape[0] < committed:
                out.append(f"{swhere}: {ds.shape[0]} samples stored but the commit log claims "
                           f"{committed}")
    return out


def _check_commit_rows(rows: np.ndarray, signals: set[str], where: str,
                       limit: int = 20) -> list[str]:
    """Rows naming known signals, non-empty, known flags; per signal contiguous blocks (a hole
    only with FLAG_GAP_BEFORE, never an overlap). At most ``limit`` lines per kind of fault."""
    out: list[str] = []

    def report(indices: np.ndarray, text: str) -> None:
        for i in indices[:limit]:
            out.append(f"{where}/commits[{int(i)}]: {text}")
        if indices.size > limit:
            out.append(f"{where}/commits: ... and {indices.size - limit} more rows: {text}")

    names = np.char.decode(rows["signal"], "utf-8", "replace") if rows.size else np.array([])
    known = np.isin(names, list(signals))
    for name in sorted(set(names[~known].tolist())):
        report(np.nonzero(names == name)[0], f"names signal {name!r}, which the run lacks")
    report(np.nonzero(known & (rows["n_samples"] == 0))[0], "block of 0 samples")
    report(np.nonzero(known & (rows["flags"] & ~np.uint32(_ALL_FLAGS) != 0))[0],
           "unknown flag bits")
    for name in signals:
        idx = np.nonzero(names == name)[0]
        if idx.size < 2:
            if idx.size == 1 and rows["first_sample"][idx[0]] != 0 and \
                    not rows["flags"][idx[0]] & FLAG_GAP_BEFORE:
                report(idx, f"block of {name} starts at {int(rows['first_sample'][idx[0]])}, "
                       "after a hole, without FLAG_GAP_BEFORE")
            continue
        first = rows["first_sample"][idx].astype(np.int64)
        end = first + rows["n_samples"][idx].astype(np.int64)
        previous_end = np.concatenate([[0], np.maximum.accumulate(end)[:-1]])
        report(idx[first < previous_end], f"block of {name} overlaps the previous block")
        hole = (first > previous_end) & (rows["flags"][idx] & FLAG_GAP_BEFORE == 0)
        report(idx[hole], f"block of {name} starts after a hole, without FLAG_GAP_BEFORE")
    return out


def _ends_of(rows: np.ndarray) -> dict[str, int]:
    """End of the last committed block of each signal named in commit rows."""
    ends: dict[str, int] = {}
    rows = rows[rows["n_samples"] > 0]
    for raw in np.unique(rows["signal"]):
        mine = rows[rows["signal"] == raw]
        ends[raw.decode("utf-8", "replace")] = int((mine["first_sample"].astype(np.int64)
                                                     + mine["n_samples"]).max())
    return ends


def _choice_problems(a: Mapping[str, Any], where: str,
                     choices: Mapping[str, Sequence[str]]) -> list[str]:
    return [f"{where}: {key} {a[key]!r} is not one of {tuple(allowed)}"
            for key, allowed in choices.items() if isinstance(a.get(key), str)
            and a[key] not in allowed]


def _check_table(ds: h5py.HLObject, where: str, dtype: np.dtype) -> list[str]:
    if not isinstance(ds, h5py.Dataset):
        return [f"{where}: not a dataset"]
    out = []
    if ds.dtype != dtype:
        out.append(f"{where}: dtype {ds.dtype} differs from the contract's {dtype}")
    if ds.ndim != 1 or ds.maxshape != (None,):
        out.append(f"{where}: must be 1-D and resizable (maxshape (None,)), has shape "
                   f"{ds.shape}, maxshape {ds.maxshape}")
    return out


def _check_events(ds: h5py.HLObject, where: str) -> list[str]:
    out = _check_table(ds, where, EVENT_DTYPE)
    if out:
        return out
    rows = ds[()]
    for i in np.nonzero(~np.isfinite(rows["t_s"]))[0]:
        out.append(f"{where}[{i}]: t_s is not finite")
    kinds = np.char.decode(rows["kind"], "utf-8", "replace").tolist() if rows.size else []
    for i, kind in enumerate(kinds):
        if kind not in EVENT_KINDS:
            out.append(f"{where}[{i}]: kind {kind!r} is not one of {EVENT_KINDS}")
    return out


def _check_series(f: h5py.File) -> list[str]:
    if "series" not in f:
        return []
    out = []
    for name, g in f["series"].items():
        where = f"/series/{name}"
        if not isinstance(g, h5py.Group):
            out.append(f"{where}: not a group")
            continue
        out += _attr_problems(g, where, {"role": "str", "unit": "str", "location": "str",
                                         "sensor": "str", "source": "str"})
        out += _choice_problems(_decode_attrs(g.attrs), where, {"role": ROLES, "unit": UNITS})
        lengths = []
        for key in ("t_s", "value"):
            if key not in g or not isinstance(g[key], h5py.Dataset):
                out.append(f"{where}/{key}: missing dataset")
                continue
            ds = g[key]
            lengths.append(ds.shape[0] if ds.ndim == 1 else -1)
            if ds.dtype != np.dtype("<f8") or ds.ndim != 1 or ds.maxshape != (None,):
                out.append(f"{where}/{key}: must be 1-D float64, resizable; is {ds.dtype} "
                           f"{ds.shape} maxshape {ds.maxshape}")
        if len(lengths) == 2 and lengths[0] != lengths[1]:
            out.append(f"{where}: t_s has {lengths[0]} samples, value {lengths[1]}")
        if "t_s" in g and g["t_s"].ndim == 1:
            t = g["t_s"][()]
            if t.size and not np.all(np.isfinite(t)):
                out.append(f"{where}/t_s: not finite at {int(np.argmin(np.isfinite(t)))}")
            bad = np.nonzero(np.diff(t) < 0)[0]
            if bad.size:
                out.append(f"{where}/t_s: decreases at index {int(bad[0]) + 1} "
                           f"({bad.size} places)")
    return out


def _check_can(g: h5py.HLObject) -> list[str]:
    if "frames" not in g:
        return ["/can/frames: missing"]
    out = _check_table(g["frames"], "/can/frames", CAN_FRAME_DTYPE)
    out += _attr_problems(g["frames"], "/can/frames", {"dbc": "str"})
    return out


def _check_truth(f: h5py.File) -> list[str]:
    out = []
    runs = f["truth"].get("runs")
    if runs is None:
        return ["/truth/runs: missing"]
    for run_id, g in runs.items():
        where = f"/truth/runs/{run_id}"
        if "runs" not in f or run_id not in f["runs"]:
            out.append(f"{where}: no such run in /runs")
        for key, value in g.attrs.items():
            if not isinstance(value, float | int | np.floating | np.integer):
                out.append(f"{where}: attribute {key!r} should be a number, got {value!r:.40}")
    return out


# ---- helpers ----------------------------------------------------------------------------------
class _StillOpenForWrite(Exception):
    """HDF5 refused a normal open because the superblock says a writer has the file."""


class _ChunkReader:
    """Reads samples of a 1-D chunked dataset whose chunks are stored raw (no filter) straight
    from the file with ``os.preadv``, into the caller's buffer.

    Why: HDF5 spends a few microseconds on every chunk it reads (the chunk index lookup, the
    selection, the type path), so a long record of 16 KiB chunks reads at about 3 GB/s from the
    page cache, not at the speed of a copy. The chunks' file addresses, taken once from HDF5
    (``H5Dchunk_iter``, about 25 ms for 22 500 chunks), make a read of many chunks a few system
    calls (chunks written one after the other lie one after the other): measured 0.33-0.40 s
    against 0.45-0.58 s for HDF5 without a chunk cache on four signals of 92 M samples.

    Where it cannot stand in for HDF5 -- a filter (compression, checksum), another byte order
    or dtype than the caller's buffer, a chunk not allocated (HDF5 returns its fill value), no
    raw descriptor (see :meth:`Session._raw_descriptor`), an HDF5 library without chunk
    iteration -- :meth:`read_into` returns False and the caller reads through HDF5.
    """

    _LISTED = 1 << 16   # chunks listed by HDF5 before they are packed into arrays

    def __init__(self, ds: h5py.Dataset, fd: int | None, dtype: np.dtype) -> None:
        self.dtype = np.dtype(dtype)
        self._fd = fd
        self._ds = ds
        self._chunk = ds.chunks[0] if ds.chunks is not None and ds.ndim == 1 else 0
        self._chunk_bytes = self._chunk * ds.dtype.itemsize
        self._usable = (fd is not None and self._chunk > 0 and ds.dtype == self.dtype
                        and ds.dtype.isnative and ds.id.get_create_plist().get_nfilters() == 0)
        # runs of chunks stored one after the other: chunks run_first..run_end-1 from address
        self._run_first = self._run_end = self._run_address = np.zeros(0, np.int64)
        self._mapped = 0                          # chunks of the dataset when it was mapped

    def read_into(self, first: int, view: np.ndarray) -> bool:
        """Samples ``first..first+view.size-1`` into ``view`` (C-contiguous); False where HDF5
        must read them."""
        if not self._usable or view.size == 0:
            return False
        C = self._chunk
        j0, j1 = first // C, (first + view.size - 1) // C + 1
        if j1 > self._mapped and not self._map_chunks():
            return False
        # the runs of chunks lying one after the other in the file that cover chunks j0..j1-1
        k0 = int(np.searchsorted(self._run_first, j0, "right")) - 1
        k1 = int(np.searchsorted(self._run_first, j1, "left"))
        if k0 < 0 or (self._run_first[k0 + 1:k1] != self._run_end[k0:k1 - 1]).any() \
                or self._run_end[k1 - 1] < j1:
            return False                                    # a chunk never written
        target = memoryview(view).cast("B")
        itemsize = self.dtype.itemsize
        for k in range(k0, k1):
            run_first = int(self._run_first[k]) * C
            lo = max(first, run_first)                      # samples of this run wanted
            hi = min(first + view.size, int(self._run_end[k]) * C)
            offset = int(self._run_address[k]) + (lo - run_first) * itemsize
            self._pread(target[(lo - first) * itemsize:(hi - first) * itemsize], offset)
        return True

    def _map_chunks(self) -> bool:
        """The runs of stored chunks (again, for a dataset that has grown); False if this HDF5
        cannot list them or one is not stored whole and raw. Memory: 24 bytes a run, and while
        listing at most _LISTED chunks' Python objects at a time (a day-long record has half a
        million chunks)."""
        indices, addresses, listed = [], [], []
        raw = True

        def take_listed() -> None:
            nonlocal raw
            n = len(listed)
            indices.append(np.fromiter((i.chunk_offset[0] for i in listed), np.int64, n))
            addresses.append(np.fromiter((i.byte_offset for i in listed), np.int64, n))
            raw = raw and not any(i.filter_mask or i.size != self._chunk_bytes for i in listed)
            listed.clear()

        def record(info, append=listed.append) -> None:
            append(info)
            if len(listed) == self._LISTED:
                take_listed()

        try:
            self._ds.id.chunk_iter(record)
        except (AttributeError, NotImplementedError, RuntimeError, OSError):
            self._usable = False
            return False
        take_listed()
        if not raw:
            self._usable = False
            return False
        index = np.concatenate(indices) // self._chunk
        order = np.argsort(index, kind="stable")
        index, address = index[order], np.concatenate(addresses)[order]
        # a new run where a chunk does not follow the one before, in the file or in the dataset
        breaks = np.flatnonzero((np.diff(index) != 1) | (np.diff(address) != self._chunk_bytes))
        starts = np.concatenate(([0], breaks + 1))[:index.size]   # no runs without chunks
        lasts = np.concatenate((breaks, [index.size - 1]))[:index.size]
        self._run_first, self._run_end = index[starts], index[lasts] + 1
        self._run_address = address[starts]
        self._mapped = -(-self._ds.id.shape[0] // self._chunk)
        return True

    def _pread(self, target: memoryview, offset: int) -> None:
        while target.nbytes:
            got = os.preadv(self._fd, [target], offset)
            if got <= 0:
                raise OSError(errno.EIO, f"file ends inside a chunk at byte {offset}")
            target, offset = target[got:], offset + got


def _check_path(path: Path) -> None:
    if not path.exists():
        raise BadFileError(f"{path}: no such file")
    if path.is_dir():
        raise BadFileError(f"{path}: is a directory, not a session file")


def _open_h5(path: Path, *, swmr: bool, mode: str = "r") -> h5py.File:
    """Open ``path`` with h5py, turning its errors into BadFileError lines."""
    _check_path(path)
    try:
        if mode == "r":
            return h5py.File(path, "r", swmr=swmr, **_READ_KW)
        return h5py.File(path, mode, libver=_LIBVER, locking=False)
    except (OSError, RuntimeError) as exc:
        text = str(exc)
        if "already open for write" in text or "consistency flags" in text:
            raise _StillOpenForWrite(text) from exc
        if "not already open for SWMR writing" in text:
            raise BadFileError(f"{path}: its writer stopped while the file was open for writing "
                               f"outside SWMR; run `rig repair {path}`") from exc
        if not h5py.is_hdf5(path):
            raise BadFileError(f"{path}: not an HDF5 file") from exc
        if "truncated" in text or "eof" in text.lower():
            raise BadFileError(f"{path}: truncated HDF5 file (shorter than its superblock "
                               "says); it cannot be read") from exc
        raise BadFileError(f"{path}: cannot open the HDF5 file: {_one_line(exc)}") from exc


def _status_flags(path: Path) -> int:
    """The superblock status flags (0 when they cannot be read: nothing to advise then)."""
    try:
        return superblock.read_superblock(path).status_flags
    except (OSError, BadFileError):
        return 0


def _open_retrying(path: Path, tries: int = 5) -> h5py.File:
    """SWMR read-only open; a live recorder is outside SWMR for a few ms between runs."""
    for _ in range(tries - 1):
        try:
            return _open_h5(path, swmr=True)
        except (BadFileError, _StillOpenForWrite):
            time.sleep(0.05)
    try:
        return _open_h5(path, swmr=True)
    except _StillOpenForWrite as exc:
        raise BadFileError(f"{path}: open for writing elsewhere; cannot read it now") from exc


def _session_attrs(path: Path, f: h5py.File) -> dict[str, Any]:
    """The file attributes, checked for format and version, rig/plan parsed from JSON."""
    try:
        attrs = _decode_attrs(f.attrs)
    except (OSError, RuntimeError) as exc:
        raise BadFileError(f"{path}: cannot read the file attributes: {_one_line(exc)}") from exc
    if attrs.get("format") != FORMAT:
        raise BadFileError(f"{path}: an HDF5 file, but not a rig session (attribute format is "
                           f"{attrs.get('format')!r}, expected {FORMAT!r})")
    version = attrs.get("format_version")
    if not isinstance(version, int | np.integer) or isinstance(version, bool):
        raise BadFileError(f"{path}: format_version {version!r} is not an integer")
    if version > FORMAT_VERSION:
        raise BadFileError(f"{path}: format_version {int(version)} is newer than this reader "
                           f"(bearing-rig reads up to {FORMAT_VERSION}); update bearing-rig")
    if version < 1:
        raise BadFileError(f"{path}: format_version {int(version)} is not a known version")
    for key in ("rig", "plan"):
        if isinstance(attrs.get(key), str):
            try:
                attrs[key] = json.loads(attrs[key])
            except ValueError:
                pass   # kept as the raw text; validate() reports it
    return attrs


def _decode_attrs(attrs: h5py.AttributeManager) -> dict[str, Any]:
    out = {}
    for key, value in attrs.items():
        if isinstance(value, bytes):
            value = value.decode("utf-8", "replace")
        elif isinstance(value, np.integer):
            value = int(value)
        elif isinstance(value, np.floating):
            value = float(value)
        out[key] = value
    return out


def _as_str(value: Any) -> str | None:
    if value is None:
        return None
    return value.decode("utf-8", "replace") if isinstance(value, bytes) else str(value)


def _rows(ds: h5py.Dataset | None, dtype: np.dtype) -> np.ndarray:
    return ds[()] if ds is not None else np.zeros(0, dtype)


def _events_frame(rows: np.ndarray) -> pd.DataFrame:
    import pandas as pd
    decode = (lambda col: [x.decode("utf-8", "replace") for x in rows[col]])
    return pd.DataFrame({"t_s": rows["t_s"].astype(np.float64), "kind": decode("kind"),
                         "channel": decode("channel"), "value": rows["value"].astype(np.float64),
                         "note": decode("note")}, columns=list(EVENT_DTYPE.names))


def _create_table(parent: h5py.Group, name: str, dtype: np.dtype, chunk: int) -> h5py.Dataset:
    return parent.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dtype, chunks=(chunk,))


def _event_row(t_s: float, kind: str, channel: str, value: float, note: str) -> np.ndarray:
    _check_choice(kind, EVENT_KINDS, "event kind")
    row = np.zeros(1, EVENT_DTYPE)
    row[0] = (float(t_s), _fixed(kind, 16), _fixed(channel, 32), float(value), _fixed(note, 80))
    return row


def _fixed(text: Any, width: int) -> bytes:
    """UTF-8 bytes of ``text`` cut to ``width`` bytes without splitting a character."""
    raw = str(text).encode("utf-8")
    if len(raw) <= width:
        return raw
    return raw[:width].decode("utf-8", "ignore").encode("utf-8")


def _limit(text: str, n: int) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= n else text[:n - 3] + "..."


def _check_name(name: str, where: str) -> None:
    if not name or "/" in name or len(name.encode()) > 32 or name != name.strip():
        raise ConfigError(f"{where}: a name must be 1..32 bytes without '/' or surrounding "
                          "spaces (it is stored in the commit log's 32-byte field)")


def _check_choice(value: str, allowed: Sequence[str], where: str) -> None:
    if value not in allowed:
        raise ConfigError(f"{where} {value!r} is not one of {tuple(allowed)}")


def _default_chunk(rate_Hz: float) -> int:
    """About 0.1 s of samples, a power of two in 4096..65536 (16..256 KiB of float32)."""
    n = 1 << max(0, round(math.log2(max(rate_Hz * 0.1, 1.0))))
    return int(min(max(n, 4096), 65536))


def _is_disk_full(exc: BaseException) -> bool:
    """h5py reports a full disk as RuntimeError with the errno only in its text."""
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT):
        return True
    text = str(exc)
    return any(s in text for s in ("No space left", "ENOSPC", "File too large", "EFBIG",
                                   "Disk quota exceeded", "errno = 28", "errno = 27"))


class _TailReserve:
    """Disk blocks held just past the end of a file being written (``fallocate`` with
    FALLOC_FL_KEEP_SIZE, Linux): the file's size does not change and readers see nothing, but a
    write past the end lands in blocks that are already the file's, so it cannot fail for want
    of space however full the disk gets. ``top_up`` follows the file's growth; ``release`` gives
    back what is left (a same-size truncate frees the blocks past the end, on ext4 and tmpfs)."""

    KEEP_SIZE = 0x01   # FALLOC_FL_KEEP_SIZE, linux/falloc.h

    def __init__(self, fd: int, nbytes: int, fallocate) -> None:
        self._fd = fd
        self._nbytes = nbytes
        self._fallocate = fallocate

    @classmethod
    def lay(cls, path: Path, nbytes: int) -> _TailReserve | None:
        """Reserve ``nbytes`` past the end of ``path``; None where that cannot be done (not
        Linux, a filesystem without preallocation). OSError on a full disk."""
        fallocate = _libc_fallocate()
        if fallocate is None:
            return None
        fd = os.open(path, os.O_RDWR)
        reserve = cls(fd, nbytes, fallocate)
        try:
            reserve.top_up()
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
                return None
            raise
        return reserve

    def top_up(self) -> None:
        """Hold ``nbytes`` past the file's present end again (blocks held already cost nothing)."""
        import ctypes

        size = os.fstat(self._fd).st_size
        if self._fallocate(self._fd, self.KEEP_SIZE, size, self._nbytes) != 0:
            code = ctypes.get_errno()
            raise OSError(code, f"fallocate: {os.strerror(code)}")

    def held(self) -> int:
        """Bytes of blocks past the end, about (the file's allocated blocks beyond its size)."""
        st = os.fstat(self._fd)
        return max(0, st.st_blocks * 512 - st.st_size)

    def release(self) -> None:
        try:
            os.ftruncate(self._fd, os.fstat(self._fd).st_size)
        except OSError:
            pass   # the blocks stay the file's until it is truncated or deleted; nothing is lost
        finally:
            os.close(self._fd)
        # a killed writer leaves them: repair() gives them back (_release_blocks_past_end)


def _libc_fallocate():
    """libc's ``fallocate(fd, mode, offset, len)`` through ctypes, or None (not Linux/glibc)."""
    import ctypes
    import sys

    if not sys.platform.startswith("linux"):
        return None
    try:
        fallocate = ctypes.CDLL(None, use_errno=True).fallocate
    except (OSError, AttributeError):
        return None
    fallocate.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int64, ctypes.c_int64]
    fallocate.restype = ctypes.c_int
    return fallocate


def _bytes_left(path: Path) -> int:
    """Bytes that can still be written to ``path``: free disk, and RLIMIT_FSIZE if set."""
    st = os.statvfs(path.parent)
    left = st.f_bavail * st.f_frsize
    try:
        import resource
        soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
        if soft != resource.RLIM_INFINITY:
            left = min(left, soft - path.stat().st_size)
    except (ImportError, OSError, ValueError):
        pass
    return left


def _discard(f: h5py.File, path: Path) -> None:
    """Close a handle whose writes failed, without letting it write anything more.

    The handle's file descriptors are found by inode (asking h5py for them crashes on a handle
    in this state) and pointed at /dev/null before the close.
    """
    try:
        target = os.stat(path)
        fds = [int(x) for x in os.listdir("/proc/self/fd")] if os.path.isdir("/proc/self/fd") \
            else range(3, 1024)
        for fd in fds:
            try:
                st = os.fstat(fd)
            except OSError:
                continue
            if (st.st_dev, st.st_ino) == (target.st_dev, target.st_ino):
                null = os.open(os.devnull, os.O_RDWR)
                os.dup2(null, fd)
                os.close(null)
    except OSError:
        pass
    try:
        f.close()
    except Exception:  # noqa: BLE001, S110 -- nothing of it reaches the file any more
        pass


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:300]


def _utc_now() -> str:
    now = datetime.now(UTC)
    return now.strftime("%Y-%m-%dT%H:%M:%S.") + f"{now.microsecond // 1000:03d}Z"
