"""The software rig: rotor, bearings, heater and controller, excitation and sensors, in one.

``Rig`` keeps simulated session time. Its thermal network and PID controller run in simulated
time (:meth:`Rig.advance`: hours cost seconds) and give the slow channels (bearing, ambient
temperatures, spindle speed, heater power). A run -- :meth:`Rig.impact_run` at standstill or
:meth:`Rig.vibration_run` at speed -- takes the bearing state at the current bearing temperature
(temperature acts THROUGH the bearing model: ball growth, thermal interference, preload,
stiffness) and gives a :class:`RunSim` that yields blocks of samples of every fast channel and
the run's ground truth (SCHEMA.md 1.8).

Determinism. A run's samples are generated in fixed internal frames of ``FRAME`` samples; every
random number comes from a generator keyed by (seed, run index, channel, stream, frame index),
and the few stateful filters (AC coupling, background) run frame after frame. The blocks a caller
asks for are cut from those frames, so the same rig file and seed give bit-identical samples
whatever the block size.

Time. A run starts at ``rig.time_s``; its samples cover ``[t_start, t_start + duration)``. The
run does not move the rig's clock: the caller advances it (``rig.advance``) over the same span
and so gets the slow channels of the run; the bearing state is that of the run's start (the
paper soaks for hours before each test, so temperatures are steady during a run).

The impact response is linear: the rotor on its bearings linearised about the preloaded state
of the run (bearing radial stiffness from :func:`rigsim.bearing.solve`), so the analysis' linear
FRF fit can recover the truth. The running response is nonlinear (:mod:`rigsim.running`).
"""
from __future__ import annotations

import json
import math
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import signal as _signal

from rigsim import description as _desc
from rigsim.errors import ConfigError, RigError
from rigsim.excitation import (
    HammerSpec,
    Hit,
    ModalArrays,
    Runout,
    draw_hits,
    half_sine,
    half_sine_free_decay,
    half_sine_modal_response,
    unbalance_force_N,
)
from rigsim.sensors import ADC, Channel, Sensor, anti_alias, decimation_taps

__all__ = ["FRAME", "Block", "ChannelSpec", "Rig", "RunSim"]

FRAME = 65536                  # internal frame (samples): the unit of random streams
OVERSAMPLE = 4                 # hammer pulses are rendered at 4 fs and anti-alias filtered
_SLOW_FRAME = 4096
_STREAM_SENSOR, _STREAM_BACKGROUND = 0, 1


@dataclass(frozen=True)
class ChannelSpec:
    """A channel as the recorder stores it (the fields of daq.store.SignalSpec)."""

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


@dataclass
class Block:
    """Consecutive samples of every fast channel: sample ``first_sample`` of the run is at
    session time ``t_first_s``."""

    t_first_s: float
    first_sample: int
    data: dict[str, np.ndarray]


# --------------------------------------------------------------------------------------------
# bearing state and rotor
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class BearingCondition:
    """The bearing pair's state at one operating point (both bearings alike: a preloaded pair
    carries the same axial force)."""

    temperature_C: float
    speed_rpm: float
    preload_N: float
    contact_angle_inner_deg: float
    contact_angle_outer_deg: float
    radial_stiffness_N_per_m: float
    axial_stiffness_N_per_m: float
    state: object = field(repr=False, compare=False, default=None)


class _Physics:
    """The rig's mechanics: the bearing model with the rig's preload arrangement, the rotor."""

    def __init__(self, d: _desc.RigDescription):
        from rigsim.bearing import preset, solve
        from rigsim.rotor import Shaft
        self.d = d
        self.geometry = preset(d.bearing)
        self._solve = solve
        self.shaft = Shaft.from_dict(d.shaft, "shaft")
        length = self.shaft.length_m
        for name, z in (("supports.front_z_m", d.supports.front_z_m),
                        ("supports.rear_z_m", d.supports.rear_z_m), ("hammer.z_m", d.hammer_z_m),
                        ("running.probe_z_m", d.probe_z_m),
                        ("running.unbalance_z_m", d.running.unbalance_z_m)):
            if z > length + 1e-9:
                raise ConfigError(f"{name} = {z}: beyond the shaft's end ({length} m)")
        self.weight_z_m = _centre_of_mass(self.shaft)
        self.extra_nodes = sorted({d.hammer_z_m, d.probe_z_m, d.running.unbalance_z_m,
                                   self.weight_z_m})
        pre = d.preload
        # the assembly: axial position of the rings at standstill, reference temperature
        self._assembly_axial_m = float(self._solve(
            self.geometry, speed_rpm=0.0, preload_N=pre.assembly_preload_N,
            mode="spring", strict=True).axial_displacement_m)
        self._ref_axial_cache: dict[tuple, np.ndarray] = {}

    def _mode_kwargs(self, speed_rpm: float, delta_T_C: float, radial_load_N=0.0) -> dict:
        """solve() arguments for the rig's preload arrangement at this operating point.

        Rigid and elastic preloads keep the rings where assembly put them (at standstill, no
        radial load), plus the thermal interference. solve() defines its rigid reference at the
        SAME speed and radial load (where the preload would be the nominal one), so the offset
        from that reference to the assembly position is added, point by point.
        """
        pre = self.d.preload
        if pre.mode == "spring":
            return {"mode": "spring"}
        loads = np.asarray(radial_load_N, dtype=float)
        key = (float(speed_rpm), loads.tobytes())
        if key not in self._ref_axial_cache:
            self._ref_axial_cache[key] = np.asarray(self._solve(
                self.geometry, speed_rpm=speed_rpm, preload_N=pre.assembly_preload_N,
                radial_load_N=loads, mode="spring", strict=True).axial_displacement_m)
        offset = (self._assembly_axial_m - self._ref_axial_cache[key]
                  + pre.thermal_interference_m_per_K * delta_T_C)
        kw = {"mode": pre.mode, "axial_offset_m": offset}
        if pre.mode == "elastic":
            kw["spring_rate_N_per_m"] = pre.spring_rate_N_per_m
        return kw

    def condition(self, temperature_C: float, speed_rpm: float) -> BearingCondition:
        dT = temperature_C - self.d.preload.reference_temperature_C
        s = self._solve(self.geometry, speed_rpm=speed_rpm, delta_T_C=dT,
                        preload_N=self.d.preload.assembly_preload_N, strict=True,
                        **self._mode_kwargs(speed_rpm, dT))
        return BearingCondition(
            temperature_C=temperature_C, speed_rpm=speed_rpm, preload_N=float(s.preload_N),
            contact_angle_inner_deg=float(s.contact_angle_inner_deg),
            contact_angle_outer_deg=float(s.contact_angle_outer_deg),
            radial_stiffness_N_per_m=float(s.radial_stiffness_N_per_m),
            axial_stiffness_N_per_m=float(s.axial_stiffness_N_per_m), state=s)

    def support_law(self, temperature_C: float, speed_rpm: float, max_load_N: float):
        """The bearing's radial characteristic at this state (a sweep of radial loads through
        the bearing model) in series with the housing: rigsim.running.SupportLaw."""
        from rigsim.running import SupportLaw
        dT = temperature_C - self.d.preload.reference_temperature_C
        loads = np.concatenate([[0.0], np.geomspace(1e-3, 1.0, 48) * max_load_N])
        s = self._solve(self.geometry, speed_rpm=speed_rpm, delta_T_C=dT,
                        preload_N=self.d.preload.assembly_preload_N, radial_load_N=loads,
                        **self._mode_kwargs(speed_rpm, dT, loads))
        ok = np.asarray(s.converged)
        if not ok[0] or ok.sum() < 8:
            from rigsim.errors import ConvergenceError
            raise ConvergenceError(f"bearing model: no radial characteristic at {temperature_C:.1f}"
                                   f" degC, {speed_rpm:g} rpm")
        r = np.asarray(s.radial_displacement_m)[ok]
        F = loads[ok]
        u = (r - r[0]) + F / self.d.supports.housing_stiffness_N_per_m
        keep = np.concatenate([[True], np.diff(u) > 0])
        return SupportLaw(u[keep], np.maximum.accumulate(F[keep]))

    def rotor(self, bearing_stiffness_N_per_m: float):
        from rigsim.rotor import Rotor, Support
        s = self.d.supports
        supports = [Support(z, bearing_stiffness_N_per_m, s.bearing_damping_N_s_per_m,
                            s.housing_stiffness_N_per_m) for z in (s.rear_z_m, s.front_z_m)]
        return Rotor(self.shaft, supports, extra_nodes_m=self.extra_nodes)

    def housing_ratio(self, bearing_stiffness_N_per_m: float) -> float:
        """Housing displacement per shaft displacement at a bearing (series springs, massless
        housing): k_b / (k_b + k_h)."""
        kh = self.d.supports.housing_stiffness_N_per_m
        if math.isinf(kh):
            return 0.0
        return bearing_stiffness_N_per_m / (bearing_stiffness_N_per_m + kh)


def _centre_of_mass(shaft) -> float:
    z0, m, mz = 0.0, 0.0, 0.0
    for s in shaft.sections:
        dm = s.area_m2 * s.length_m
        m += dm
        mz += dm * (z0 + s.length_m / 2)
        z0 += s.length_m
    return round(mz / m, 6)


def _modal_arrays(model) -> ModalArrays:
    return ModalArrays(np.asarray(model.poles), np.asarray(model.residues),
                       float(model.residual_compliance_m_per_N))


# --------------------------------------------------------------------------------------------
# the rig
# --------------------------------------------------------------------------------------------

class Rig:
    """The simulated test rig of a rig file (see the module docstring)."""

    def __init__(self, description: _desc.RigDescription, *, seed: int = 0):
        from rigsim.thermal import ThermalSystem
        self._d = description
        self.seed = int(seed)
        self._physics = _Physics(description)
        self._thermal = ThermalSystem.from_dict(description.thermal, "thermal")
        self._adc = ADC(bits=description.adc_bits, full_scale_V=description.adc_full_scale_V)
        self._sensors = {c.name: Sensor(model=c.sensor or c.name,
                                        unit=_desc.FAST_QUANTITIES[c.measures],
                                        sensitivity_V_per_unit=c.sensitivity,
                                        sensitivity_unit=c.sensitivity_unit,
                                        range_min=c.range_min, range_max=c.range_max,
                                        noise_rms=c.noise_rms, highpass_Hz=c.highpass_Hz)
                         for c in description.channels}
        self._run_count = 0
        self._speed_from_rpm = 0.0
        self._speed_to_rpm = 0.0
        self._speed_change_s = 0.0
        self._hammer = HammerSpec(**{k: v for k, v in description.hammer.items()})

    @classmethod
    def from_file(cls, path: str | Path | None = None, *, seed: int = 0) -> Rig:
        """The rig of a rig file (None: rigsim/rigs/default.toml)."""
        d = _desc.load(path)
        try:
            return cls(d, seed=seed)
        except RigError as exc:
            raise type(exc)(f"{d.path}: {exc}") from None

    # description and channels ------------------------------------------------------------
    @property
    def description(self) -> dict:
        """The rig file's content (JSON-able), its path and the seed."""
        raw = json.loads(json.dumps(self._d.raw, default=str))
        return {"file": Path(self._d.path).name, "seed": self.seed, **raw}

    @property
    def fast_channels(self) -> list[ChannelSpec]:
        out = []
        for c in self._d.channels:
            ch = Channel(self._sensors[c.name], self._d.sample_rate_Hz, self._adc)
            lo, hi = ch.range
            out.append(ChannelSpec(c.name, c.role, _desc.FAST_QUANTITIES[c.measures],
                                   self._d.sample_rate_Hz, c.location, c.direction, c.sensor,
                                   c.sensitivity, c.sensitivity_unit, lo, hi))
        return out

    @property
    def slow_channels(self) -> list[ChannelSpec]:
        return [ChannelSpec(c.name, c.role, _desc.SLOW_QUANTITIES[c.measures],
                            self._d.slow_rate_Hz, c.location, "", c.sensor)
                for c in self._d.slow_channels]

    # time, setpoints, slow channels ------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return self._thermal.time_s

    @property
    def bearing_temperature_C(self) -> float:
        net = self._thermal.network
        return 0.5 * (net.temperature_C("front_bearing") + net.temperature_C("rear_bearing"))

    @property
    def speed_rpm(self) -> float:
        """The spindle speed now (ramping at ``slow.speed_ramp_rpm_per_s`` after set_speed)."""
        return float(self._speed_at(np.array([self.time_s]))[0])

    def set_setpoint(self, temperature_C: float | None) -> None:
        """The heater controller's setpoint (None: heater off)."""
        if temperature_C is not None and not math.isfinite(temperature_C):
            raise ConfigError(f"setpoint temperature {temperature_C!r} must be a number")
        self._thermal.set_setpoint(temperature_C)

    def set_speed(self, speed_rpm: float) -> None:
        """The drive's speed command; the spindle ramps to it."""
        if not (math.isfinite(speed_rpm) and speed_rpm >= 0):
            raise ConfigError(f"speed {speed_rpm!r} rpm must be >= 0")
        self._speed_from_rpm = self.speed_rpm
        self._speed_to_rpm = float(speed_rpm)
        self._speed_change_s = self.time_s

    def _speed_at(self, t_s: np.ndarray) -> np.ndarray:
        ramp = self._d.speed_ramp_rpm_per_s
        a, b = self._speed_from_rpm, self._speed_to_rpm
        elapsed = np.clip(np.asarray(t_s, dtype=float) - self._speed_change_s, 0.0, None)
        step = elapsed * ramp
        # exactly the commanded speed once the ramp is over (callers compare with ==)
        return np.where(step >= abs(b - a), b, a + np.sign(b - a) * step)

    def advance(self, duration_s: float, callback=None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Run the thermal network and the controller for ``duration_s`` of simulated time and
        return the slow channels sampled at ``slow.sample_rate_Hz`` over (now, now + duration]:
        name -> (t_s, value)."""
        if not (math.isfinite(duration_s) and duration_s >= 0):
            raise ConfigError(f"advance: duration_s = {duration_s!r} must be >= 0")
        period = 1.0 / self._d.slow_rate_Hz
        trace = self._thermal.advance(duration_s, sample_period_s=period)
        t = trace.t_s
        k = np.round(t / period).astype(np.int64)
        out = {}
        for i, c in enumerate(self._d.slow_channels):
            if c.measures == "front_bearing_temperature":
                v = trace.node("front_bearing")
            elif c.measures == "rear_bearing_temperature":
                v = trace.node("rear_bearing")
            elif c.measures == "ambient_temperature":
                v = np.full(len(t), self._thermal.network.ambient_C)
            elif c.measures == "spindle_speed":
                v = self._speed_at(t)
            else:
                v = trace.heater_power_W.copy()
            if c.noise_rms > 0 and len(t):
                v = v + c.noise_rms * self._slow_noise(i, k)
            if c.resolution > 0:
                v = np.round(v / c.resolution) * c.resolution
            if c.measures in ("spindle_speed", "heater_power"):
                v = np.maximum(v, 0.0)
            out[c.name] = (t, v)
        if callback is not None:
            callback(1.0, "advanced")
        return out

    def _slow_noise(self, channel: int, k: np.ndarray) -> np.ndarray:
        """Unit normal noise for slow samples k, keyed by sample index (any call pattern)."""
        out = np.empty(len(k))
        frames = k // _SLOW_FRAME
        for f in np.unique(frames):
            sel = frames == f
            rng = np.random.default_rng([self.seed, 0x51, channel, int(f)])
            out[sel] = rng.standard_normal(_SLOW_FRAME)[k[sel] - f * _SLOW_FRAME]
        return out

    # runs ----------------------------------------------------------------------------------------
    def bearing_condition(self, speed_rpm: float | None = None) -> BearingCondition:
        """The bearing pair's state now (or at another speed), from the bearing model."""
        return self._physics.condition(self.bearing_temperature_C,
                                       self._speed_to_rpm if speed_rpm is None else speed_rpm)

    def impact_run(self, n_hits: int, record_length_s: float, *,
                   hit_interval_s: float | None = None) -> RunSim:
        """Hammer hits at the nose at standstill: one hit per ``hit_interval_s`` (default the
        record length), each 10 % into its interval with a small random jitter; the run lasts
        ``n_hits * hit_interval_s``."""
        if self._speed_to_rpm != 0.0 or self.speed_rpm != 0.0:
            raise ConfigError("impact runs need the spindle at standstill (set_speed(0) first)")
        if not (isinstance(n_hits, (int, np.integer)) and n_hits >= 1):
            raise ConfigError(f"impact run: n_hits = {n_hits!r} must be an integer >= 1")
        if not (math.isfinite(record_length_s) and record_length_s > 0):
            raise ConfigError(f"impact run: record_length_s = {record_length_s!r} must be > 0")
        interval = record_length_s if hit_interval_s is None else float(hit_interval_s)
        if not (math.isfinite(interval) and interval >= record_length_s):
            raise ConfigError(f"impact run: hit_interval_s = {hit_interval_s!r} must be >= the "
                              f"record length {record_length_s}")
        run = self._next_run()
        return _ImpactRun(self, run, int(n_hits), float(record_length_s), interval)

    def vibration_run(self, duration_s: float) -> RunSim:
        """The running spindle at the commanded speed for ``duration_s``."""
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ConfigError(f"vibration run: duration_s = {duration_s!r} must be > 0")
        if self._speed_to_rpm <= 0:
            raise ConfigError("vibration run: the spindle is at standstill (set_speed first)")
        run = self._next_run()
        return _VibrationRun(self, run, float(duration_s))

    def _next_run(self) -> int:
        self._run_count += 1
        return self._run_count


# --------------------------------------------------------------------------------------------
# runs
# --------------------------------------------------------------------------------------------

class RunSim(ABC):
    """One simulated run: blocks of every fast channel, and the truth."""

    kind = ""

    def __init__(self, rig: Rig, run_index: int, duration_s: float):
        self._rig = rig
        self.run_index = run_index
        self.t_start_s = rig.time_s
        self.sample_rate_Hz = rig._d.sample_rate_Hz
        self.n_samples = round(duration_s * self.sample_rate_Hz)
        self.duration_s = self.n_samples / self.sample_rate_Hz
        self.channels = rig.fast_channels
        self.temperature_C = rig.bearing_temperature_C
        self._truth_cache: dict | None = None
        self._stats: dict[str, list] | None = None

    # the frame machinery ---------------------------------------------------------------------
    def _noise(self, channel: int, stream: int, frame: int, n: int = FRAME) -> np.ndarray:
        # SFC64 (Chris Doty-Humphrey's Small Fast Chaotic PRNG; a 64-bit counter in its state:
        # at least 2**64 draws per stream before any repeat) behind numpy's ziggurat draws
        # normals about 10-30 % faster than the default PCG64;
        # every (seed, run, channel, stream, frame) key gets its own SeedSequence-seeded
        # stream, so streams stay independent and frames reproducible in any order.
        key = np.random.SeedSequence([self._rig.seed, self.run_index, channel, stream, frame])
        return np.random.Generator(np.random.SFC64(key)).standard_normal(n)

    @abstractmethod
    def _clean_frame(self, frame: int, start: int, stop: int, state: dict) -> dict[str, np.ndarray]:
        """The noise-free physical signal of every channel over samples [start, stop);
        ``state`` carries filter states from one frame to the next."""

    def _frames(self, *, measured: bool = True) -> Iterator[tuple[int, dict, dict]]:
        rig = self._rig
        chans = {c.name: Channel(rig._sensors[c.name], self.sample_rate_Hz, rig._adc)
                 for c in rig._d.channels}
        for name, ch in chans.items():
            ch.reset(self._dc_level(name))
        state: dict = {}
        n_frames = -(-self.n_samples // FRAME)
        for f in range(n_frames):
            start, stop = f * FRAME, min((f + 1) * FRAME, self.n_samples)
            clean = self._clean_frame(f, start, stop, state)
            out = {}
            if measured:
                for i, c in enumerate(rig._d.channels):
                    noise = self._noise(i, _STREAM_SENSOR, f)[:stop - start]
                    out[c.name] = chans[c.name].measure(clean[c.name], noise)
            yield start, clean, out

    def blocks(self, block_size: int) -> Iterator[Block]:
        """The run's samples in blocks of ``block_size`` (the last one shorter)."""
        if not (isinstance(block_size, (int, np.integer)) and block_size >= 1):
            raise ConfigError(f"block_size = {block_size!r} must be an integer >= 1")
        names = [c.name for c in self._rig._d.channels]
        buf = {n: [] for n in names}
        buffered, emitted = 0, 0
        stats = _Stats(names)
        fs = self.sample_rate_Hz
        for start, clean, out in self._frames():
            stats.add(clean)
            for n in names:
                buf[n].append(out[n])
            buffered += len(out[names[0]])
            last = start + FRAME >= self.n_samples
            while buffered >= block_size or (last and buffered):
                take = min(block_size, buffered)
                data = {}
                for n in names:
                    data[n], buf[n] = _split(buf[n], take)
                yield Block(self.t_start_s + emitted / fs, emitted, data)
                emitted += take
                buffered -= take
        if self._truth_cache is None:
            self._truth_cache = self._truth(stats)

    def truth(self) -> dict:
        """SCHEMA 1.8 attributes of this run (a full pass over the run if blocks() was not
        consumed to the end)."""
        if self._truth_cache is None:
            stats = _Stats([c.name for c in self._rig._d.channels])
            for _, clean, _ in self._frames(measured=False):
                stats.add(clean)
            self._truth_cache = self._truth(stats)
        return dict(self._truth_cache)

    def _dc_level(self, name: str) -> float:
        """The DC level of a channel's physical signal, on which AC couplings have settled."""
        return 0.0

    @abstractmethod
    def _truth(self, stats: _Stats) -> dict:
        """The run's SCHEMA 1.8 attributes from the physics and the whole-run statistics."""

    def _state_truth(self, cond: BearingCondition, rotor) -> dict:
        modes = rotor.modes(1)
        return {
            "bearing_temperature_C": cond.temperature_C,
            "preload_N": cond.preload_N,
            "static_stiffness_N_per_m": float(rotor.static_stiffness(self._rig._d.hammer_z_m)),
            "natural_frequency_Hz": float(modes.frequencies_Hz[0]),
            "damping_ratio": float(modes.damping_ratios[0]),
            "contact_angle_inner_deg": cond.contact_angle_inner_deg,
            "contact_angle_outer_deg": cond.contact_angle_outer_deg,
            "bearing_radial_stiffness_N_per_m": cond.radial_stiffness_N_per_m,
            "bearing_axial_stiffness_N_per_m": cond.axial_stiffness_N_per_m,
        }


def _split(pieces: list[np.ndarray], n: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """The first ``n`` samples of consecutive pieces, and the pieces left: a view when they lie
    in the first piece, else a copy of just those samples (not of everything buffered)."""
    head: list[np.ndarray] = []
    got = 0
    for k, piece in enumerate(pieces):
        need = n - got
        if len(piece) >= need:
            rest = ([piece[need:]] if len(piece) > need else []) + pieces[k + 1:]
            if not head:
                return piece[:need], rest
            head.append(piece[:need])
            return np.concatenate(head), rest
        head.append(piece)
        got += len(piece)
    raise ValueError(f"_split: {n} samples asked of {got} buffered")


class _Stats:
    """Whole-run mean, rms about the mean and peak-to-peak, accumulated frame by frame."""

    def __init__(self, names):
        self.n = 0
        self.s1 = {k: 0.0 for k in names}
        self.s2 = {k: 0.0 for k in names}
        self.lo = {k: math.inf for k in names}
        self.hi = {k: -math.inf for k in names}

    def add(self, clean: dict) -> None:
        for k, x in clean.items():
            if k not in self.s1 or not len(x):
                continue
            # plain reductions (no BLAS call: its threads contend on a shared machine)
            self.s1[k] += float(np.add.reduce(x))
            self.s2[k] += float(np.einsum("i,i", x, x))      # no temporary x * x
            self.lo[k] = min(self.lo[k], float(np.minimum.reduce(x)))
            self.hi[k] = max(self.hi[k], float(np.maximum.reduce(x)))
        self.n += len(next(iter(clean.values())))

    def rms(self, k: str) -> float:
        mean = self.s1[k] / self.n
        return math.sqrt(max(self.s2[k] / self.n - mean * mean, 0.0))

    def peak_to_peak(self, k: str) -> float:
        return self.hi[k] - self.lo[k]


class _ImpactRun(RunSim):
    kind = "impact"

    def __init__(self, rig: Rig, run_index: int, n_hits: int, record_length_s: float,
                 interval_s: float):
        super().__init__(rig, run_index, n_hits * interval_s)
        d, ph = rig._d, rig._physics
        self.record_length_s = record_length_s
        self.condition = ph.condition(self.temperature_C, 0.0)
        k_b = self.condition.radial_stiffness_N_per_m
        self.rotor = ph.rotor(k_b)
        f_max = 0.45 * self.sample_rate_Hz
        ratio = ph.housing_ratio(k_b)
        self._responses = {}
        for c in d.channels:
            if c.measures == "nose_displacement":
                self._responses[c.name] = (_modal_arrays(self.rotor.modal_model(
                    d.hammer_z_m, d.probe_z_m, f_max_Hz=f_max)), 0, 1.0)
            elif c.measures.endswith("housing_acceleration"):
                z = d.supports.front_z_m if c.measures.startswith("front") else d.supports.rear_z_m
                self._responses[c.name] = (_modal_arrays(self.rotor.modal_model(
                    d.hammer_z_m, z, f_max_Hz=f_max)), 2, ratio)
            if c.direction not in ("", "x", "radial") and c.measures != "hammer_force":
                # the hammer strikes along x: a y channel sees no linear response
                self._responses[c.name] = (ModalArrays(np.zeros(0, complex),
                                                       np.zeros(0, complex)), 0, 0.0)
        rng = np.random.default_rng([rig.seed, run_index, 0xA11])
        jitter = rng.uniform(-0.02, 0.02, n_hits) * interval_s
        times = (np.arange(n_hits) + 0.1) * interval_s + jitter
        force_range = min(ch.range_max for ch in self.channels if ch.role == "hammer_force")
        self.hits: list[Hit] = draw_hits(rig._hammer, times, rng, force_range_N=force_range)
        # no hit's response reaches beyond the next hit's interval
        self._support_samples = int(interval_s * self.sample_rate_Hz)
        self._cache: dict[int, dict[str, np.ndarray]] = {}
        self._hit_start = np.array([math.floor(h.t_s * self.sample_rate_Hz) - _GUARD
                                    for h in self.hits])

    def _render_hit(self, i: int) -> dict[str, np.ndarray]:
        """Every channel's response to hit i over its support: anti-alias filtered where the
        pulse is broadband (rendered at OVERSAMPLE fs), the exact free decay after it. A mode's
        decay is cut where it has fallen below 1e-7 of the channel's largest modal amplitude."""
        hit, fs = self.hits[i], self.sample_rate_Hz
        n0 = int(self._hit_start[i])
        end_pulse = max(p.t_s + p.duration_s for p in hit.pulses)
        n_window = math.ceil(end_pulse * fs) + _GUARD - n0    # samples rendered filtered
        half = (len(decimation_taps(OVERSAMPLE)) - 1) // 2
        # oversampled grid covering the window plus the FIR's reach on both sides
        t_fine = (n0 + np.arange(-half, n_window * OVERSAMPLE + half) / OVERSAMPLE) / fs
        t_ref = (n0 + n_window) / fs                                # start of the free decay
        out = {}
        for c in self._rig._d.channels:
            if c.measures == "hammer_force":
                fine = sum(half_sine(t_fine - p.t_s, p.peak_N, p.duration_s) for p in hit.pulses)
                tail = np.zeros(0)
            else:
                model, deriv, gain = self._responses[c.name]
                if gain == 0.0 or not len(model.poles):
                    out[c.name] = np.zeros(n_window)
                    continue
                fine = gain * sum(half_sine_modal_response(t_fine - p.t_s, model, p.peak_N,
                                                           p.duration_s, derivative=deriv)
                                  for p in hit.pulses)
                coef = gain * sum(half_sine_free_decay(model, p.peak_N, p.duration_s,
                                                       derivative=deriv)
                                  * np.exp(model.poles * (t_ref - p.t_s)) for p in hit.pulses)
                tail = _free_decay(coef, model.poles, fs, self._support_samples)
            filtered = anti_alias(fine, OVERSAMPLE)[half // OVERSAMPLE:][:n_window]
            out[c.name] = np.concatenate([filtered, tail])
        return out

    def _clean_frame(self, frame, start, stop, state):
        data = {c.name: np.zeros(stop - start) for c in self._rig._d.channels}
        for i in range(len(self.hits)):
            n0 = int(self._hit_start[i])
            if n0 >= stop:
                break
            if n0 + self._support_samples + 4 * _GUARD < start and i not in self._cache:
                continue
            if i not in self._cache:
                self._cache[i] = self._render_hit(i)
            rendered = self._cache[i]
            n_total = max(len(v) for v in rendered.values())
            if n0 + n_total <= start:
                del self._cache[i]
                continue
            a, b = max(start, n0), min(stop, n0 + n_total)
            if a < b:
                for name, arr in rendered.items():
                    bb = min(b, n0 + len(arr))
                    if a < bb:
                        data[name][a - start:bb - start] += arr[a - n0:bb - n0]
        return data

    def _truth(self, stats):
        t = self._state_truth(self.condition, self.rotor)
        t["n_hits"] = len(self.hits)
        t["double_hits"] = [j for j, h in enumerate(self.hits) if h.is_double]
        t["overrange_hits"] = [j for j, h in enumerate(self.hits) if h.is_overrange]
        return t


def _free_decay(coef: np.ndarray, poles: np.ndarray, fs: float, max_samples: int) -> np.ndarray:
    """``2 Re sum_k C_k e^{p_k n / fs}`` for n = 0, 1, ...; each mode until its envelope is below
    1e-7 of the largest coefficient (at most ``max_samples``)."""
    mag = np.abs(coef)
    if not len(coef) or mag.max() == 0:
        return np.zeros(0)
    floor = 1e-7 * mag.max()
    with np.errstate(divide="ignore"):
        t_end = np.where(mag > floor, np.log(mag / floor) / -poles.real, 0.0)
    n_k = np.minimum(np.ceil(t_end * fs).astype(np.int64), max_samples)
    out = np.zeros(int(n_k.max()))
    for c, p, n in zip(coef, poles, n_k):
        if n > 0:
            # e^{p n / fs} as a running product (relative error ~ n * 1e-16, far below 1e-7)
            z = np.full(n, np.exp(p / fs))
            z[0] = c
            out[:n] += 2.0 * np.cumprod(z).real
    return out


_GUARD = 48   # output samples rendered through the anti-alias filter before and after a pulse


class _VibrationRun(RunSim):
    kind = "vibration"

    def __init__(self, rig: Rig, run_index: int, duration_s: float):
        from rigsim.bearing import defect_frequencies
        from rigsim.running import solve_periodic
        super().__init__(rig, run_index, duration_s)
        d, ph = rig._d, rig._physics
        run = d.running
        self.speed_rpm = rig._speed_to_rpm
        # harmonics above the alias-free band would fold: the DAQ filter removes them
        harmonics = max(1, min(run.harmonics, int(0.45 * self.sample_rate_Hz
                                                   / (self.speed_rpm / 60.0))))
        self.condition = ph.condition(self.temperature_C, self.speed_rpm)
        mass = ph.shaft.mass_kg
        self.unbalance_N = unbalance_force_N(mass, run.balance_grade_mm_per_s, self.speed_rpm)
        weight = mass * run.gravity_m_per_s2
        max_load = 20.0 * (weight + self.unbalance_N) + 50.0
        law = ph.support_law(self.temperature_C, self.speed_rpm, max_load)
        # linear springs of the rotor: the tangent of the law at the weight's static deflection
        static_r = weight / max(law.tangent_stiffness(0.0), 1.0)
        k_lin = law.tangent_stiffness(static_r)
        kh = d.supports.housing_stiffness_N_per_m
        k_b_lin = 1.0 / (1.0 / k_lin - 1.0 / kh) if math.isfinite(kh) else k_lin
        if not k_b_lin > 0:
            k_b_lin = self.condition.radial_stiffness_N_per_m
        self.rotor = ph.rotor(k_b_lin)
        zs = [d.supports.front_z_m, d.supports.rear_z_m]
        self.periodic = solve_periodic(
            self.rotor, [law, law], zs, [k_lin, k_lin], kh, speed_rpm=self.speed_rpm,
            unbalance_N=self.unbalance_N, unbalance_z_m=run.unbalance_z_m, weight_N=weight,
            weight_z_m=ph.weight_z_m, nose_z_m=d.probe_z_m, harmonics=harmonics)
        self.support_law = law
        self.ball_pass = self._ball_pass(run, k_lin, kh) if run.ball_pass_harmonics else None
        # one period of every channel, finely tabulated
        p = self.periodic
        n_tab = _TABLE
        runout = Runout(run.runout_m, run.runout_phase_rad)
        phase = 2 * np.pi * np.arange(n_tab) / n_tab
        self._tables = {}
        self._bp_tables: dict[str, np.ndarray] = {}
        self._lines = {}
        freqs = defect_frequencies(ph.geometry, self.speed_rpm,
                                   self.condition.contact_angle_inner_deg)
        # the waviness is the bearings', the same in every run and seen by every sensor: one
        # phase per line and bearing, keyed by the seed only
        line_rng = np.random.default_rng([rig.seed, 0x11E])
        self._waviness_phases = {key: line_rng.uniform(0, 2 * np.pi, 2) for key in _LINES}
        for c in d.channels:
            y = c.direction == "y"
            if c.measures == "nose_displacement":
                tab = p.waveform(p.nose_y if y else p.nose_x, n_tab) + runout(phase)
            elif c.measures.endswith("housing_acceleration"):
                b = 0 if c.measures.startswith("front") else 1
                tab = p.waveform((p.housing_y if y else p.housing_x)[b], n_tab, derivative=2)
            else:
                tab = np.zeros(n_tab)
            self._tables[c.name] = np.append(tab, tab[0])       # closed for interpolation
            if self.ball_pass is not None:
                bp = self.ball_pass
                if c.measures == "nose_displacement":
                    A = bp.nose_y if y else bp.nose_x
                elif c.measures.endswith("housing_acceleration"):
                    A = (bp.housing_acc_y if y else bp.housing_acc_x)[b]
                else:
                    A = None
                if A is not None and np.any(A != 0):
                    self._bp_tables[c.name] = bp.table(A, _BP_PHI, _BP_BETA)
            self._lines[c.name] = self._bearing_lines(c, freqs, k_b_lin)
        self._background = {}
        fs = self.sample_rate_Hz
        sos = _signal.butter(2, min(run.background_corner_Hz, 0.45 * fs), fs=fs, output="sos")
        gain = math.sqrt(np.sum(_signal.sosfilt(sos, np.r_[1.0, np.zeros(1 << 15)]) ** 2))
        for c in d.channels:
            rms = {"nose_displacement": run.background_displacement_rms_m}.get(
                c.measures, run.background_acceleration_rms_m_per_s2
                if c.measures.endswith("acceleration") else 0.0)
            # as (b, a) with the rms folded into b: lfilter costs about half of sosfilt
            self._background[c.name] = ((sos[0, :3] * (rms / gain), sos[0, 3:])
                                        if rms > 0 else None)
        self._cycles_per_sample = (self.speed_rpm / 60.0) / fs
        # ball-pass tables as bilinear coefficients per cell, every channel in one row:
        # x = c0 + c1 wb + c2 wp + c3 wp wb (one gather per sample for all channels)
        self._bp_names = self._ball_pass_channels(run)
        self._bp_cells = None
        if self._bp_names:
            cells = np.empty((_BP_PHI * _BP_BETA, len(self._bp_names), 4))
            for j, name in enumerate(self._bp_names):
                t = self._bp_tables[name]
                t = np.concatenate([t, t[:1]], axis=0)
                t = np.concatenate([t, t[:, :1]], axis=1)          # closed in both phases
                a, b, c, e = t[:-1, :-1], t[:-1, 1:], t[1:, :-1], t[1:, 1:]
                for k, v in enumerate((a, b - a, c - a, e - c - b + a)):
                    cells[:, j, k] = v.ravel()
            # single precision: the ball-pass part is a small addition (1e-7 of itself is far
            # below the ADC's resolution) and half the memory traffic is half its cost
            self._bp_cells = cells.astype(np.float32)
            # the same coefficients as one contiguous table per channel and term, in double
            # precision: four plain gathers and an in-place Horner scheme per channel cost
            # about half of the gather of whole cells and the einsum
            self._bp_coef = [[np.ascontiguousarray(cells[:, j, k]) for k in range(4)]
                             for j in range(len(self._bp_names))]
            self._frame_bp_cycles = (np.arange(FRAME) * self._ball_pass_cycles_per_sample) % 1.0
        names = [c.name for c in d.channels]
        # lines: per frequency, the phasor over one frame and every channel's amplitude
        by_freq: dict[float, dict[int, complex]] = {}
        for ci, n in enumerate(names):
            for f, amp in self._lines[n]:
                by_freq.setdefault(f, {})[ci] = amp
        k = np.arange(FRAME)
        self._line_phasors = []
        # every channel's lines in one matrix product per frame (one pass instead of four per
        # line and channel): the basis rows are the cos and sin of each line over a frame
        self._line_basis = np.empty((2 * len(by_freq), FRAME)) if by_freq else None
        for j, (f, amps) in enumerate(sorted(by_freq.items())):
            phasor = np.exp(2j * np.pi * f / fs * k)
            self._line_basis[2 * j], self._line_basis[2 * j + 1] = phasor.real, phasor.imag
            self._line_phasors.append((f, None, amps))
        self._line_channels = sorted({ci for _, _, amps in self._line_phasors for ci in amps})
        # per-frame constants of the table lookup: the shaft cycles of a frame's samples from
        # its first one, and every table's slope between points (None: an all-zero table)
        self._frame_cycles = (np.arange(FRAME) * self._cycles_per_sample) % 1.0
        self._slopes = {name: (np.diff(tab) if np.any(tab) else None)
                        for name, tab in self._tables.items()}

    def _dc_level(self, name: str) -> float:
        return float(np.mean(self._tables[name][:-1]))

    def _ball_pass_channels(self, run) -> list[str]:
        """The channels whose ball-pass part is synthesised: those where its mean square is at
        least ``running.ball_pass_min_power_fraction`` of the rest of the channel's (periodic
        response, lines, background). A part below it changes the channel's rms by less than
        half that fraction; it is left out of the samples and the truth alike."""
        keep = []
        for c in self._rig._d.channels:
            if c.name not in self._bp_tables:
                continue
            tab = self._tables[c.name][:-1]
            rest = float(np.var(tab)) + sum(abs(a) ** 2 / 2 for _, a in self._lines[c.name])
            rest += {"nose_displacement": run.background_displacement_rms_m}.get(
                c.measures, run.background_acceleration_rms_m_per_s2) ** 2
            part = float(np.mean(self._bp_tables[c.name] ** 2))
            if part >= run.ball_pass_min_power_fraction * rest:
                keep.append(c.name)
        return keep

    def _ball_pass(self, run, k_lin: float, kh: float):
        """The ball-by-ball part (rigsim.running.ball_pass_response): the varying compliance of
        each bearing under the load it carries over the period just solved, at the ball pass
        (BPFO at the run's contact angle) and its sidebands, on the linear rotor."""
        from rigsim.bearing import defect_frequencies
        from rigsim.running import ball_law, ball_pass_response
        ph, d, p = self._rig._physics, self._rig._d, self.periodic
        n_phase = max(32, 4 * run.ball_pass_sidebands + 4)
        loads_x = np.array([p.waveform(f, n_phase) for f in p.support_x])
        loads_y = np.array([p.waveform(f, n_phase) for f in p.support_y])
        cond = self.condition
        k_bearing = 1.0 / (1.0 / k_lin - 1.0 / kh) if math.isfinite(kh) else k_lin
        reach = 5.0 * float(np.hypot(loads_x, loads_y).max()) / k_bearing + 1e-6
        law = ball_law(ph.geometry, speed_rpm=self.speed_rpm,
                       delta_T_C=self.temperature_C - d.preload.reference_temperature_C,
                       ring_axial_m=float(cond.state.axial_displacement_m) + ph.geometry.axial_play_m,
                       max_approach_m=reach)
        bpfo = float(defect_frequencies(ph.geometry, self.speed_rpm,
                                        cond.contact_angle_inner_deg)["bpfo_Hz"])
        self._ball_pass_cycles_per_sample = bpfo / self.sample_rate_Hz
        return ball_pass_response(
            self.rotor, law, loads_x, loads_y, [d.supports.front_z_m, d.supports.rear_z_m],
            [k_lin, k_lin], kh, shaft_frequency_Hz=self.speed_rpm / 60.0,
            ball_pass_frequency_Hz=bpfo, nose_z_m=d.probe_z_m,
            harmonics=run.ball_pass_harmonics, sidebands=run.ball_pass_sidebands,
            f_max_Hz=0.45 * self.sample_rate_Hz, n_cage=max(32, 4 * run.ball_pass_harmonics + 4))

    def _bearing_lines(self, c, freqs: dict, k_b: float) -> list[tuple[float, complex]]:
        """Lines from the bearings' waviness (cage: ball-size variation, BPFO/BPFI: raceway
        waviness, BSF: ball waviness): a geometric error w at a contact is a force k_b w on the
        rotor, through the rotor's receptance at the line frequency. Frequencies above the
        alias-free band are left out (the DAQ filter removes them)."""
        d = self._rig._d
        waviness = d.running.waviness_m
        out = []
        for key in _LINES:
            w = waviness[key]
            f = float(freqs[f"{key}_Hz"])
            if w <= 0 or not f < 0.45 * self.sample_rate_Hz or c.measures == "hammer_force":
                continue
            amp = 0.0j
            phases = self._waviness_phases[key]
            for zb, ph in zip((d.supports.front_z_m, d.supports.rear_z_m), phases):
                force = k_b * w * np.exp(1j * ph)
                if c.measures == "nose_displacement":
                    amp += self.rotor.receptance(np.array([f]), zb, d.probe_z_m)[0] * force
                else:
                    zr = d.supports.front_z_m if c.measures.startswith("front") \
                        else d.supports.rear_z_m
                    ratio = self._rig._physics.housing_ratio(k_b)
                    amp += (-(2 * np.pi * f) ** 2 * ratio
                            * self.rotor.receptance(np.array([f]), zb, zr)[0] * force)
            if c.direction == "y":
                amp = amp * np.exp(-0.5j * np.pi)  # isotropic rotor: a quarter period later
            out.append((f, complex(amp)))
        return out

    def _clean_frame(self, frame, start, stop, state):
        m = stop - start
        # shaft cycles since the frame's start plus the start's phase: in [0, 2), equal to the
        # cycles since the run's start modulo 1 (three passes instead of six)
        cyc = self._frame_cycles[:m] + (start * self._cycles_per_sample) % 1.0
        pos = cyc * _TABLE
        i0 = pos.astype(np.intp)
        w = pos - i0
        np.bitwise_and(i0, _TABLE - 1, out=i0)         # modulo the period (_TABLE = 2**13)
        fs = self.sample_rate_Hz
        lines = {}
        if self._line_basis is not None:
            coef = np.zeros((len(self._line_channels), self._line_basis.shape[0]))
            for j, (f, _, amps) in enumerate(self._line_phasors):
                shift = np.exp(2j * np.pi * f / fs * start)      # the line's phase at `start`
                for r, ci in enumerate(self._line_channels):
                    if ci in amps:
                        amp = amps[ci] * shift
                        coef[r, 2 * j], coef[r, 2 * j + 1] = amp.real, -amp.imag
            lines = dict(zip(self._line_channels, coef @ self._line_basis[:, :m]))
        ball_pass = {}
        if self._bp_cells is not None:
            # bilinear in (shaft phase, ball-pass phase)
            bcyc = self._frame_bp_cycles[:m] + (start * self._ball_pass_cycles_per_sample) % 1.0
            # both phases in [0, 2) cycles: the cell indices wrap by masking (powers of two)
            wp = cyc * _BP_PHI
            j0 = wp.astype(np.intp)
            wp -= j0
            np.bitwise_and(j0, _BP_PHI - 1, out=j0)
            wb = bcyc * _BP_BETA
            k0 = wb.astype(np.intp)
            wb -= k0
            np.bitwise_and(k0, _BP_BETA - 1, out=k0)
            j0 *= _BP_BETA
            j0 += k0                                   # the cell of every sample
            for name, (c0, c1, c2, c3) in zip(self._bp_names, self._bp_coef):
                v = c3[j0]
                v *= wb
                v += c2[j0]
                v *= wp                                # (c2 + c3 wb) wp
                t = c1[j0]
                t *= wb
                v += t
                v += c0[j0]                            # + c1 wb + c0
                ball_pass[name] = v
        data = {}
        for ci, c in enumerate(self._rig._d.channels):
            slope = self._slopes[c.name]
            if slope is None:                          # no periodic response on this channel
                x = np.zeros(m)
            else:                                      # linear interpolation in the period
                x = self._tables[c.name][i0]
                tmp_slope = slope[i0]
                tmp_slope *= w
                x += tmp_slope
            if ci in lines:
                x += lines[ci]
            if c.name in ball_pass:
                x += ball_pass[c.name]
            bg = self._background[c.name]
            if bg is not None:
                b_bg, a_bg = bg
                zi = state.get(("bg", ci))
                if zi is None:
                    zi = np.zeros(2)
                white = self._noise(ci, _STREAM_BACKGROUND, frame)[:m]
                y, state[("bg", ci)] = _signal.lfilter(b_bg, a_bg, white, zi=zi)
                x += y
            data[c.name] = x
        return data

    def _truth(self, stats):
        t = self._state_truth(self.condition, self.rotor)
        t["speed_rpm"] = self.speed_rpm
        for c in self._rig._d.channels:
            if c.measures == "hammer_force":
                continue
            t[f"rms_{c.name}"] = stats.rms(c.name)
            t[f"peak_to_peak_{c.name}"] = stats.peak_to_peak(c.name)
        return t


_LINES = ("cage", "bpfo", "bpfi", "bsf")
_TABLE = 8192   # points per shaft period of the tabulated periodic response
_BP_PHI, _BP_BETA = 128, 128   # ball-pass table: shaft phase x ball-pass phase
