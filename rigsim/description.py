"""The rig file (TOML): parsed and validated into dataclasses, one clear error per mistake.

A rig file describes one test rig: the shaft (``[shaft]``, :meth:`rigsim.rotor.Shaft.from_dict`),
the bearings and their preload (``[bearings]``, ``[preload]``, ``[supports]``), the hammer
(``[hammer]``), the running excitation (``[running]``), the DAQ (``[daq]``), the fast channels
(``[[channels]]``), the slow channels (``[slow]``, ``[[slow_channels]]``) and the thermal network
with its heater and controller (``[thermal]``, :meth:`rigsim.thermal.ThermalSystem.from_dict`).
Every table is checked for unknown and missing keys; a bad value raises
:class:`~rigsim.errors.ConfigError` (or :class:`~rigsim.errors.GeometryError` for a bearing or
shaft that cannot exist) with the file and the key in its one-line message.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rigsim.errors import ConfigError, RigError
from rigsim.tomlfile import read_toml

DEFAULT_RIG = Path(__file__).resolve().parent / "rigs" / "default.toml"

FAST_ROLES = ("hammer_force", "displacement", "acceleration")
SLOW_ROLES = ("bearing_temperature", "ambient_temperature", "spindle_speed", "heater_power")
# what a fast channel measures -> its physical quantity's unit
FAST_QUANTITIES = {"hammer_force": "N", "nose_displacement": "m",
                   "front_housing_acceleration": "m/s^2", "rear_housing_acceleration": "m/s^2"}
SLOW_QUANTITIES = {"front_bearing_temperature": "degC", "rear_bearing_temperature": "degC",
                   "ambient_temperature": "degC", "spindle_speed": "rpm", "heater_power": "W"}


# --------------------------------------------------------------------------------------------
# table helpers
# --------------------------------------------------------------------------------------------

_NUMBER, _INT, _STR, _BOOL, _LIST, _TABLE = "number", "integer", "string", "boolean", "list", "table"


class _Table:
    """Strict access to one TOML table: every key must be known, required keys present."""

    def __init__(self, data: Any, where: str, known: set[str], required: set[str] = frozenset()):
        if not isinstance(data, dict):
            raise ConfigError(f"{where}: a table is needed, got {data!r}")
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"{where}.{unknown[0]}: unknown key (known: {', '.join(sorted(known))})")
        missing = sorted(required - set(data))
        if missing:
            raise ConfigError(f"{where}.{missing[0]}: missing value")
        self.data, self.where = data, where

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = None) -> Any:
        return self.data.get(key, default)

    def number(self, key: str, default: float | None = None, *, minimum: float | None = None,
               positive: bool = False, allow_inf: bool = False, maximum: float | None = None
               ) -> float:
        if key not in self.data:
            if default is None:
                raise ConfigError(f"{self.where}.{key}: missing value")
            return float(default)
        v = self.data[key]
        name = f"{self.where}.{key}"
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ConfigError(f"{name} = {v!r}: a number is needed")
        v = float(v)
        if math.isnan(v) or (math.isinf(v) and not allow_inf):
            raise ConfigError(f"{name} = {v}: a finite number is needed")
        if positive and not v > 0:
            raise ConfigError(f"{name} = {v:g}: must be > 0")
        if minimum is not None and v < minimum:
            raise ConfigError(f"{name} = {v:g}: must be >= {minimum:g}")
        if maximum is not None and v > maximum:
            raise ConfigError(f"{name} = {v:g}: must be <= {maximum:g}")
        return v

    def integer(self, key: str, default: int | None = None, *, minimum: int = 0) -> int:
        if key not in self.data:
            if default is None:
                raise ConfigError(f"{self.where}.{key}: missing value")
            return default
        v = self.data[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
            raise ConfigError(f"{self.where}.{key} = {v!r}: an integer >= {minimum} is needed")
        return v

    def string(self, key: str, default: str | None = None, *, choices=None) -> str:
        if key not in self.data:
            if default is None:
                raise ConfigError(f"{self.where}.{key}: missing value")
            return default
        v = self.data[key]
        if not isinstance(v, str):
            raise ConfigError(f"{self.where}.{key} = {v!r}: a string is needed")
        if choices is not None and v not in choices:
            raise ConfigError(f"{self.where}.{key} = {v!r}: one of {', '.join(choices)}")
        return v

    def numbers(self, key: str, default: tuple = (), *, minimum: float | None = None
                ) -> tuple[float, ...]:
        v = self.data.get(key, list(default))
        if not isinstance(v, list) or any(isinstance(x, bool) or not isinstance(x, (int, float))
                                          for x in v):
            raise ConfigError(f"{self.where}.{key} = {v!r}: a list of numbers is needed")
        if minimum is not None and any(x < minimum for x in v):
            raise ConfigError(f"{self.where}.{key} = {v!r}: every value must be >= {minimum:g}")
        return tuple(float(x) for x in v)


# --------------------------------------------------------------------------------------------
# the described rig
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PreloadSpec:
    """How the bearing pair is preloaded, and how the preload follows temperature.

    ``assembly_preload_N``: the preload set at assembly, at standstill and the reference
    temperature. ``mode``: spring (constant force), rigid (axial position fixed) or elastic
    (a spring of ``spring_rate_N_per_m``). ``thermal_interference_m_per_K``: the extra axial
    approach of each bearing's rings per kelvin of bearing temperature above the reference (axial
    growth of shaft against housing and of the rings); it acts in rigid and elastic mode only.
    """

    mode: str
    assembly_preload_N: float
    reference_temperature_C: float
    thermal_interference_m_per_K: float
    spring_rate_N_per_m: float | None


@dataclass(frozen=True)
class SupportSpec:
    """Where the bearings sit and what carries them: housing stiffness and bearing damping."""

    front_z_m: float
    rear_z_m: float
    housing_stiffness_N_per_m: float
    bearing_damping_N_s_per_m: float


@dataclass(frozen=True)
class RunningSpec:
    """The running excitation (see rigsim.running): unbalance, gravity, runout, bearing lines,
    background, and the harmonic-balance resolution."""

    balance_grade_mm_per_s: float
    unbalance_z_m: float
    gravity_m_per_s2: float
    runout_m: tuple[float, ...]
    runout_phase_rad: tuple[float, ...]
    harmonics: int
    waviness_m: dict[str, float]
    background_displacement_rms_m: float
    background_acceleration_rms_m_per_s2: float
    background_corner_Hz: float
    ball_pass_harmonics: int = 4     # ball-by-ball varying compliance: BPFO harmonics (0: off)
    ball_pass_sidebands: int = 6     # shaft-order sidebands of each
    ball_pass_min_power_fraction: float = 1e-6   # synthesised where it matters at least this


@dataclass(frozen=True)
class FastChannelSpec:
    name: str
    role: str
    measures: str
    location: str
    direction: str
    sensor: str
    sensitivity: float           # V per engineering unit
    sensitivity_unit: str
    range_min: float
    range_max: float
    noise_rms: float
    highpass_Hz: float


@dataclass(frozen=True)
class SlowChannelSpec:
    name: str
    role: str
    measures: str
    location: str
    sensor: str
    noise_rms: float
    resolution: float


@dataclass(frozen=True)
class RigDescription:
    """Everything a rig file says, validated. ``raw`` is the parsed TOML (JSON-able)."""

    name: str
    path: str
    bearing: str
    shaft: dict
    supports: SupportSpec
    preload: PreloadSpec
    hammer_z_m: float
    hammer: dict
    probe_z_m: float
    running: RunningSpec
    sample_rate_Hz: float
    adc_bits: int
    adc_full_scale_V: float
    channels: tuple[FastChannelSpec, ...]
    slow_rate_Hz: float
    slow_channels: tuple[SlowChannelSpec, ...]
    speed_ramp_rpm_per_s: float
    thermal: dict
    raw: dict


_TOP = {"rig", "shaft", "bearings", "supports", "preload", "hammer", "running", "daq",
        "channels", "slow", "slow_channels", "thermal"}


def load(path: str | Path | None = None) -> RigDescription:
    """Read and validate a rig file (None: the default rig, ``rigsim/rigs/default.toml``)."""
    p = Path(path) if path is not None else DEFAULT_RIG
    data = read_toml(p, "rig file")
    try:
        return parse(data, str(p))
    except RigError as exc:
        raise type(exc)(f"{p}: {exc}") from None


def parse(data: dict, path: str = "<rig>") -> RigDescription:
    """Validate a parsed rig file; errors name the key (``section.key``)."""
    top = _Table(data, "rig file", _TOP, _TOP - {"slow_channels"})
    rig = _Table(data["rig"], "rig", {"name", "bearing", "description"}, {"name", "bearing"})
    bearing = rig.string("bearing")
    _check_bearing(bearing)
    shaft = data["shaft"]
    _check_shaft(shaft)

    b = _Table(data["bearings"], "bearings", {"arrangement"})
    b.string("arrangement", "back-to-back", choices=("back-to-back", "face-to-face"))

    s = _Table(data["supports"], "supports",
               {"front_z_m", "rear_z_m", "housing_stiffness_N_per_m", "bearing_damping_N_s_per_m"},
               {"front_z_m", "rear_z_m", "housing_stiffness_N_per_m"})
    supports = SupportSpec(
        front_z_m=s.number("front_z_m", minimum=0.0), rear_z_m=s.number("rear_z_m", minimum=0.0),
        housing_stiffness_N_per_m=s.number("housing_stiffness_N_per_m", positive=True,
                                           allow_inf=True),
        bearing_damping_N_s_per_m=s.number("bearing_damping_N_s_per_m", 0.0, minimum=0.0))
    if not supports.rear_z_m < supports.front_z_m:
        raise ConfigError(f"supports.front_z_m = {supports.front_z_m}: must lie beyond "
                          f"rear_z_m = {supports.rear_z_m}")

    pre = _Table(data["preload"], "preload",
                 {"mode", "assembly_preload_N", "reference_temperature_C",
                  "thermal_interference_m_per_K", "spring_rate_N_per_m"},
                 {"mode", "assembly_preload_N"})
    mode = pre.string("mode", choices=("spring", "rigid", "elastic"))
    preload = PreloadSpec(
        mode=mode, assembly_preload_N=pre.number("assembly_preload_N", positive=True),
        reference_temperature_C=pre.number("reference_temperature_C", 20.0),
        thermal_interference_m_per_K=pre.number("thermal_interference_m_per_K", 0.0),
        spring_rate_N_per_m=(pre.number("spring_rate_N_per_m", positive=True)
                             if mode == "elastic" else None))

    h = _Table(data["hammer"], "hammer",
               {"z_m", "tip", "nominal_peak_N", "peak_spread", "double_hit_probability",
                "overrange_probability", "head_mass_kg"}, {"z_m", "tip", "nominal_peak_N"})
    hammer_z = h.number("z_m", minimum=0.0)
    hammer = {"tip": h.string("tip"), "nominal_peak_N": h.number("nominal_peak_N", positive=True)}
    for key, dflt in (("peak_spread", 0.15), ("double_hit_probability", 0.08),
                      ("overrange_probability", 0.03), ("head_mass_kg", 0.16)):
        hammer[key] = h.number(key, dflt, minimum=0.0)
    from rigsim.excitation import HammerSpec
    HammerSpec(**hammer)

    r = _Table(data["running"], "running",
               {"balance_grade_mm_per_s", "unbalance_z_m", "gravity_m_per_s2", "probe_z_m",
                "runout_m", "runout_phase_rad", "harmonics", "waviness_m",
                "background_displacement_rms_m", "background_acceleration_rms_m_per_s2",
                "background_corner_Hz", "ball_pass_harmonics", "ball_pass_sidebands",
                "ball_pass_min_power_fraction"},
               {"balance_grade_mm_per_s", "unbalance_z_m", "probe_z_m"})
    wav = _Table(r.raw("waviness_m", {}), "running.waviness_m", {"cage", "bpfo", "bpfi", "bsf"})
    runout = r.numbers("runout_m", (0.3e-6,), minimum=0.0)
    phases = r.numbers("runout_phase_rad", (0.0,) * len(runout))
    if len(phases) != len(runout):
        raise ConfigError(f"running.runout_phase_rad: {len(phases)} phases for {len(runout)} "
                          "runout harmonics")
    running = RunningSpec(
        balance_grade_mm_per_s=r.number("balance_grade_mm_per_s", minimum=0.0),
        unbalance_z_m=r.number("unbalance_z_m", minimum=0.0),
        gravity_m_per_s2=r.number("gravity_m_per_s2", 9.80665, minimum=0.0),
        runout_m=runout, runout_phase_rad=phases, harmonics=r.integer("harmonics", 16, minimum=1),
        waviness_m={k: wav.number(k, 0.0, minimum=0.0) for k in ("cage", "bpfo", "bpfi", "bsf")},
        background_displacement_rms_m=r.number("background_displacement_rms_m", 0.0, minimum=0.0),
        background_acceleration_rms_m_per_s2=r.number("background_acceleration_rms_m_per_s2",
                                                      0.0, minimum=0.0),
        background_corner_Hz=r.number("background_corner_Hz", 2000.0, positive=True),
        ball_pass_harmonics=r.integer("ball_pass_harmonics", 4),
        ball_pass_sidebands=r.integer("ball_pass_sidebands", 6),
        ball_pass_min_power_fraction=r.number("ball_pass_min_power_fraction", 1e-6, minimum=0.0))
    for key, limit in (("ball_pass_harmonics", 16), ("ball_pass_sidebands", 24)):
        if getattr(running, key) > limit:
            raise ConfigError(f"running.{key} = {getattr(running, key)}: at most {limit} (the "
                              "ball-pass table's resolution)")
    probe_z = r.number("probe_z_m", minimum=0.0)

    d = _Table(data["daq"], "daq", {"sample_rate_Hz", "bits", "full_scale_V"}, {"sample_rate_Hz"})
    fs = d.number("sample_rate_Hz", positive=True)
    bits = d.integer("bits", 24, minimum=8)
    full_scale = d.number("full_scale_V", 5.0, positive=True)

    channels = tuple(_fast_channel(c, f"channels[{i}]")
                     for i, c in enumerate(_list(data["channels"], "channels")))
    _unique([c.name for c in channels], "channels")
    for needed in ("hammer_force", "nose_displacement"):
        if needed not in [c.measures for c in channels]:
            raise ConfigError(f"channels: no channel measures {needed!r}")

    sl = _Table(data["slow"], "slow", {"sample_rate_Hz", "speed_ramp_rpm_per_s"},
                {"sample_rate_Hz"})
    slow_rate = sl.number("sample_rate_Hz", positive=True)
    ramp = sl.number("speed_ramp_rpm_per_s", 2000.0, positive=True)
    slow_channels = tuple(_slow_channel(c, f"slow_channels[{i}]")
                          for i, c in enumerate(_list(data.get("slow_channels", []),
                                                      "slow_channels")))
    _unique([c.name for c in slow_channels] + [c.name for c in channels], "channel names")

    thermal = data["thermal"]
    if not isinstance(thermal, dict):
        raise ConfigError("thermal: a table is needed")
    from rigsim.thermal import ThermalSystem
    nodes = ThermalSystem.from_dict(thermal, "thermal").network.nodes
    for node in ("front_bearing", "rear_bearing"):
        if node not in nodes:
            raise ConfigError(f"thermal.nodes.{node}: missing value (the bearing temperatures)")
    del top
    return RigDescription(
        name=rig.string("name"), path=path, bearing=bearing, shaft=shaft, supports=supports,
        preload=preload, hammer_z_m=hammer_z, hammer=hammer, probe_z_m=probe_z, running=running,
        sample_rate_Hz=fs, adc_bits=bits, adc_full_scale_V=full_scale, channels=channels,
        slow_rate_Hz=slow_rate, slow_channels=slow_channels, speed_ramp_rpm_per_s=ramp,
        thermal=thermal, raw=data)


def _list(v: Any, where: str) -> list:
    if not isinstance(v, list):
        raise ConfigError(f"{where}: a list of tables ([[{where}]]) is needed")
    return v


def _unique(names: list[str], where: str) -> None:
    seen = set()
    for n in names:
        if n in seen:
            raise ConfigError(f"{where}: the name {n!r} is used twice")
        seen.add(n)


def _fast_channel(c: Any, where: str) -> FastChannelSpec:
    t = _Table(c, where, {"name", "role", "measures", "location", "direction", "sensor",
                          "sensitivity", "sensitivity_unit", "range_min", "range_max",
                          "noise_rms", "highpass_Hz"},
               {"name", "role", "measures", "sensitivity", "sensitivity_unit", "range_min",
                "range_max"})
    role = t.string("role", choices=FAST_ROLES)
    measures = t.string("measures", choices=tuple(FAST_QUANTITIES))
    range_min, range_max = t.number("range_min"), t.number("range_max")
    if not range_max > 0:
        raise ConfigError(f"{where}.range_max = {range_max:g}: the range must reach above zero")
    if not range_min < 0:
        raise ConfigError(f"{where}.range_min = {range_min:g}: the range must reach below zero")
    return FastChannelSpec(
        name=t.string("name"), role=role, measures=measures, location=t.string("location", ""),
        direction=t.string("direction", ""), sensor=t.string("sensor", ""),
        sensitivity=t.number("sensitivity", positive=True),
        sensitivity_unit=t.string("sensitivity_unit"), range_min=range_min, range_max=range_max,
        noise_rms=t.number("noise_rms", 0.0, minimum=0.0),
        highpass_Hz=t.number("highpass_Hz", 0.0, minimum=0.0))


def _slow_channel(c: Any, where: str) -> SlowChannelSpec:
    t = _Table(c, where, {"name", "role", "measures", "location", "sensor", "noise_rms",
                          "resolution"}, {"name", "role", "measures"})
    return SlowChannelSpec(
        name=t.string("name"), role=t.string("role", choices=SLOW_ROLES),
        measures=t.string("measures", choices=tuple(SLOW_QUANTITIES)),
        location=t.string("location", ""), sensor=t.string("sensor", ""),
        noise_rms=t.number("noise_rms", 0.0, minimum=0.0),
        resolution=t.number("resolution", 0.0, minimum=0.0))


def _check_bearing(name: str) -> None:
    """The bearing must be a preset that exists as a real bearing (GeometryError otherwise)."""
    from rigsim.bearing import preset
    try:
        preset(name)
    except RigError as exc:
        raise type(exc)(f"rig.bearing = {name!r}: {exc}") from None


def _check_shaft(shaft: Any) -> None:
    from rigsim.rotor import Shaft
    Shaft.from_dict(shaft, "shaft")
