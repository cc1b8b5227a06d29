"""Campaign plans: temperature steps, soak conditions, impact and vibration runs (TOML).

A plan is a list of steps. At each step the heater setpoint is changed, the rig soaks until a
condition holds (a minimum time, and/or the bearing temperature settled within a band around the
setpoint for a while, with a timeout), then the step's runs are recorded in order::

    name = "paper"
    description = "20 to 60 C in 10 K steps"

    [defaults.soak]             # used by every step that has no soak of its own
    duration_s = 600            # at least this long after the setpoint change
    settle_band_C = 0.5         # and |T_bearing - setpoint| <= band ...
    settle_time_s = 120         # ... without a break for this long
    timeout_s = 7200            # give up waiting for the band after this long
    on_timeout = "continue"     # or "fail"

    [[defaults.runs]]           # used by every step that has no runs of its own
    kind = "impact"
    n_hits = 10
    record_length_s = 1.0
    trigger_level_N = 20.0
    pretrigger_s = 0.01

    [[defaults.runs]]
    kind = "vibration"
    speed_rpm = 5000
    duration_s = 10

    [[steps]]
    setpoint_C = 20.0

Units are those an operator reads: degC, rpm, seconds, newtons. Every mistake is one
:class:`rigsim.errors.ConfigError` naming the file and the key, e.g.
``plan.toml: steps[2].runs[0]: unknown key 'hitz'``.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path

from rigsim.errors import ConfigError
from rigsim.tomlfile import read_toml

# What a heated spindle rig can reach: below it needs a chiller, above it cooks the grease.
SETPOINT_RANGE_C = (-20.0, 150.0)
SPEED_RANGE_RPM = (0.0, 60000.0)
MAX_DURATION_S = 7 * 24 * 3600.0
MAX_HITS = 1000

SHIPPED_PLANS = ("paper", "paper-fine", "quick")


@dataclass(frozen=True)
class Soak:
    """When a step's soak is over: after ``duration_s``, and (when ``settle_band_C`` is set) once
    the bearing temperature has stayed within ``settle_band_C`` of the setpoint for
    ``settle_time_s``. After ``timeout_s`` without settling, ``on_timeout`` decides."""

    duration_s: float = 0.0
    settle_band_C: float | None = None
    settle_time_s: float = 0.0
    timeout_s: float | None = None
    on_timeout: str = "continue"  # "continue" (with a marker event) or "fail"


@dataclass(frozen=True)
class ImpactRun:
    """Hammer hits at standstill (or at ``speed_rpm``): ``n_hits`` records of
    ``record_length_s`` each, triggered on the hammer force at ``trigger_level_N`` with
    ``pretrigger_s`` kept before the trigger. ``hit_interval_s`` paces the simulator's hits."""

    n_hits: int
    record_length_s: float = 1.0
    trigger_level_N: float = 20.0
    pretrigger_s: float = 0.01
    hit_interval_s: float | None = None
    speed_rpm: float = 0.0
    label: str = ""
    kind: str = "impact"


@dataclass(frozen=True)
class VibrationRun:
    """The spindle running at ``speed_rpm`` for ``duration_s``."""

    speed_rpm: float
    duration_s: float
    label: str = ""
    kind: str = "vibration"


RunSpec = ImpactRun | VibrationRun


@dataclass(frozen=True)
class Step:
    index: int
    setpoint_C: float
    soak: Soak
    runs: tuple[RunSpec, ...]
    label: str = ""


@dataclass(frozen=True)
class Plan:
    name: str
    steps: tuple[Step, ...]
    description: str = ""
    preload_N: float | None = None
    source: str = ""

    def to_dict(self) -> dict:
        """The plan with every default filled in (JSON-able, for the session's ``plan``)."""
        out = {"name": self.name, "description": self.description, "preload_N": self.preload_N,
               "source": self.source, "steps": []}
        for step in self.steps:
            out["steps"].append({"index": step.index, "setpoint_C": step.setpoint_C,
                                 "label": step.label, "soak": asdict(step.soak),
                                 "runs": [asdict(run) for run in step.runs]})
        return out

    def n_runs(self) -> int:
        return sum(len(step.runs) for step in self.steps)

    def nominal_duration_s(self) -> float:
        """Soak minimum and run lengths added up (a lower bound of the real duration)."""
        total = 0.0
        for step in self.steps:
            total += max(step.soak.duration_s, step.soak.settle_time_s)
            for run in step.runs:
                total += run_duration_s(run)
        return total


def plan_from_dict(data: dict, *, source: str = "plan") -> Plan:
    """The plan of :meth:`Plan.to_dict` (a session's ``plan`` attribute), checked again."""
    def clean(d: dict, drop: tuple[str, ...] = ()) -> dict:
        return {k: v for k, v in d.items() if v is not None and k not in drop}

    try:
        document = clean({"name": data.get("name"), "description": data.get("description"),
                          "preload_N": data.get("preload_N")})
        document["steps"] = [
            {**clean({"setpoint_C": step["setpoint_C"], "label": step.get("label")}),
             "soak": clean(step["soak"]),
             "runs": [clean(run) for run in step["runs"]]}
            for step in data["steps"]]
    except (KeyError, TypeError) as exc:
        raise ConfigError(f"{source}: not a plan: missing {exc}") from None
    return parse_plan(document, source=source)


def run_duration_s(run: RunSpec) -> float:
    """How long a run lasts when nothing goes wrong."""
    if isinstance(run, VibrationRun):
        return run.duration_s
    return run.n_hits * (run.hit_interval_s or run.record_length_s)


def shipped_plan_path(name: str) -> Path:
    """The path of a plan shipped in ``daq/plans`` (``paper``, ``paper-fine``, ``quick``)."""
    if name not in SHIPPED_PLANS:
        raise ConfigError(f"no shipped plan {name!r}: choose one of {', '.join(SHIPPED_PLANS)}")
    return Path(str(resources.files("daq") / "plans" / f"{name}.toml"))


def load_plan(path: str | Path) -> Plan:
    """Read and check a plan file; a shipped plan's name (``paper``) works as well."""
    path = Path(path)
    if not path.exists() and str(path) in SHIPPED_PLANS:
        path = shipped_plan_path(str(path))
    return parse_plan(read_toml(path, "plan file"), source=str(path))


def parse_plan(document: dict, *, source: str = "plan") -> Plan:
    """Check a plan given as a dict (as TOML parses it) and build the :class:`Plan`."""
    top = _Table(document, source, "")
    top.allow("name", "description", "preload_N", "defaults", "steps")
    name = top.string("name", default=Path(source).stem)
    description = top.string("description", default="")
    preload_N = top.number("preload_N", default=None, minimum=0.0)
    defaults = top.table("defaults", required=False)
    default_soak = default_runs = None
    if defaults is not None:
        defaults.allow("soak", "runs")
        soak_table = defaults.table("soak", required=False)
        default_soak = _soak(soak_table) if soak_table is not None else None
        default_runs = _runs(defaults, "runs") if "runs" in defaults.data else None
    step_tables = top.array_of_tables("steps")
    if not step_tables:
        raise ConfigError(f"{source}: 'steps' is empty: a plan needs at least one step")
    steps = []
    for index, table in enumerate(step_tables):
        table.allow("setpoint_C", "label", "soak", "runs")
        setpoint = table.number("setpoint_C", minimum=SETPOINT_RANGE_C[0],
                                maximum=SETPOINT_RANGE_C[1])
        label = table.string("label", default="")
        soak_table = table.table("soak", required=False)
        soak = _soak(soak_table) if soak_table is not None else default_soak
        if soak is None:
            raise ConfigError(f"{table.where}: no soak: give {table.path('soak')} or defaults.soak")
        runs = _runs(table, "runs") if "runs" in table.data else default_runs
        if not runs:
            raise ConfigError(f"{table.where}: no runs: give {table.path('runs')} or defaults.runs")
        steps.append(Step(index=index, setpoint_C=setpoint, soak=soak, runs=tuple(runs),
                          label=label))
    return Plan(name=name, description=description, steps=tuple(steps), preload_N=preload_N,
                source=source)


def _soak(table: _Table) -> Soak:
    table.allow("duration_s", "settle_band_C", "settle_time_s", "timeout_s", "on_timeout")
    duration = table.number("duration_s", default=0.0, minimum=0.0, maximum=MAX_DURATION_S)
    band = table.number("settle_band_C", default=None, minimum=0.0, exclusive_minimum=True,
                        maximum=50.0)
    settle_time = table.number("settle_time_s", default=0.0, minimum=0.0, maximum=MAX_DURATION_S)
    timeout = table.number("timeout_s", default=None, minimum=0.0, exclusive_minimum=True,
                           maximum=MAX_DURATION_S)
    on_timeout = table.string("on_timeout", default="continue", choices=("continue", "fail"))
    if band is None and settle_time > 0:
        raise ConfigError(f"{table.where}: settle_time_s needs settle_band_C")
    if band is None and duration == 0:
        raise ConfigError(f"{table.where}: a soak needs duration_s > 0 or settle_band_C")
    if timeout is not None and timeout < max(duration, settle_time):
        raise ConfigError(f"{table.where}: timeout_s = {timeout:g} is shorter than the soak "
                          f"itself ({max(duration, settle_time):g} s)")
    return Soak(duration_s=duration, settle_band_C=band, settle_time_s=settle_time,
                timeout_s=timeout, on_timeout=on_timeout)


def _runs(table: _Table, key: str) -> list[RunSpec]:
    runs = []
    for run_table in table.array_of_tables(key):
        kind = run_table.string("kind", choices=("impact", "vibration"))
        run_table.allow("kind", "label", *(_IMPACT_KEYS if kind == "impact" else _VIBRATION_KEYS))
        label = run_table.string("label", default="")
        if kind == "impact":
            record_length = run_table.number("record_length_s", default=1.0, minimum=0.0,
                                             exclusive_minimum=True, maximum=60.0)
            run = ImpactRun(
                n_hits=run_table.integer("n_hits", minimum=1, maximum=MAX_HITS),
                record_length_s=record_length,
                trigger_level_N=run_table.number("trigger_level_N", default=20.0, minimum=0.0,
                                                 exclusive_minimum=True),
                pretrigger_s=run_table.number("pretrigger_s", default=0.01, minimum=0.0,
                                              maximum=record_length, exclusive_maximum=True),
                hit_interval_s=run_table.number("hit_interval_s", default=None,
                                                minimum=record_length, maximum=600.0),
                speed_rpm=run_table.number("speed_rpm", default=0.0, minimum=SPEED_RANGE_RPM[0],
                                           maximum=SPEED_RANGE_RPM[1]),
                label=label)
        else:
            run = VibrationRun(
                speed_rpm=run_table.number("speed_rpm", minimum=SPEED_RANGE_RPM[0],
                                           maximum=SPEED_RANGE_RPM[1]),
                duration_s=run_table.number("duration_s", minimum=0.0, exclusive_minimum=True,
                                            maximum=MAX_DURATION_S),
                label=label)
        runs.append(run)
    return runs


_IMPACT_KEYS = ("n_hits", "record_length_s", "trigger_level_N", "pretrigger_s", "hit_interval_s",
                "speed_rpm")
_VIBRATION_KEYS = ("speed_rpm", "duration_s")
_REQUIRED = object()


class _Table:
    """A TOML table being checked, which knows where it is for the error messages."""

    def __init__(self, data: dict, source: str, path: str):
        self.data, self.source, self._path = data, source, path

    @property
    def where(self) -> str:
        return f"{self.source}: {self._path}" if self._path else self.source

    def path(self, key: str) -> str:
        return f"{self._path}.{key}" if self._path else key

    def _get(self, key: str, default, required: bool):
        if key in self.data:
            return self.data[key]
        if required:
            raise ConfigError(f"{self.where}: missing key {key!r}")
        return default

    def number(self, key: str, *, default=_REQUIRED, minimum: float | None = None,
               maximum: float | None = None, exclusive_minimum: bool = False,
               exclusive_maximum: bool = False):
        value = self._get(key, default, required=default is _REQUIRED)
        if value is default:
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{self.where}: {key} = {value!r} is not a finite number")
        value = float(value)
        low_bad = minimum is not None and (value <= minimum if exclusive_minimum else value < minimum)
        high_bad = maximum is not None and (value >= maximum if exclusive_maximum else value > maximum)
        if low_bad or high_bad:
            low = "" if minimum is None else ("> " if exclusive_minimum else ">= ") + f"{minimum:g}"
            high = "" if maximum is None else ("< " if exclusive_maximum else "<= ") + f"{maximum:g}"
            bounds = " and ".join(b for b in (low, high) if b)
            raise ConfigError(f"{self.where}: {key} = {value:g} is impossible: it must be {bounds}")
        return value

    def integer(self, key: str, *, minimum: int, maximum: int) -> int:
        value = self._get(key, None, required=True)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{self.where}: {key} = {value!r} is not a whole number")
        if not minimum <= value <= maximum:
            raise ConfigError(f"{self.where}: {key} = {value} is impossible: it must be "
                              f">= {minimum} and <= {maximum}")
        return value

    def string(self, key: str, *, default=_REQUIRED,
               choices: tuple[str, ...] | None = None) -> str:
        value = self._get(key, default, required=default is _REQUIRED)
        if not isinstance(value, str):
            raise ConfigError(f"{self.where}: {key} = {value!r} is not a string")
        if choices is not None and value not in choices:
            raise ConfigError(f"{self.where}: {key} = {value!r}: choose one of "
                              f"{', '.join(repr(c) for c in choices)}")
        return value

    def table(self, key: str, *, required: bool = True) -> _Table | None:
        value = self._get(key, None, required=required)
        if value is None:
            return None
        if not isinstance(value, dict):
            raise ConfigError(f"{self.where}: {key} must be a table ([{self.path(key)}])")
        return _Table(value, self.source, self.path(key))

    def array_of_tables(self, key: str) -> list[_Table]:
        value = self._get(key, None, required=True)
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise ConfigError(f"{self.where}: {key} must be an array of tables ([[{self.path(key)}]])")
        return [_Table(v, self.source, f"{self.path(key)}[{i}]") for i, v in enumerate(value)]

    def allow(self, *keys: str) -> None:
        """Refuse any key but these, before anything else is read: a misspelt key is named
        as such, not reported as the missing key it was meant to be."""
        unknown = [key for key in self.data if key not in keys]
        if unknown:
            raise ConfigError(f"{self.where}: unknown key {unknown[0]!r}")
