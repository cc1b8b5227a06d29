"""A whole session analysed: the result of SCHEMA.md section 2, CSV tables and UFF 58 files.

``analyze_session(path)`` opens the session read-only through ``daq.store`` (never writing into
it), analyses every run, and returns a :class:`SessionResult` whose ``to_dict()`` is the JSON of
SCHEMA.md section 2: what cannot be computed is ``None`` with a line in a ``warnings`` list,
never left out and never invented. A crashed session is analysed up to its commit log (the store
returns committed samples only) and its warnings are carried into the result.

Channel choice (analysis finds channels by role, never by name):
- impact runs: the force is the ``hammer_force`` signal; the response the ``displacement``
  signal at the hammer's location and direction (else the first displacement, else the first
  acceleration). Several hammers: the first, with a warning.
- vibration runs: every ``displacement`` and ``acceleration`` signal.
- a run's temperature: the mean of its ``bearing_temperature`` signals over the run, else of the
  session's ``bearing_temperature`` series over the run window (``analysis.trend``).

Extra keys beside SCHEMA's (readers ignore unknown keys): per impact run ``force_signal``,
``response_signal``, ``static_fit_band_Hz``, ``static_stiffness_modal_sum_N_per_m``,
``damping_ratio_uncorrected``, ``windows``; per rejected hit ``detail``; per vibration signal
``one_x_amplitude``, ``one_x_phase_deg`` and (with zones) ``velocity_zone``; per vibration run
``defect_frequencies_Hz``.
"""
from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor, as_completed, wait
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from analysis.frf import FRF, ROLE_QUANTITY, hit_spectra
from analysis.impact import CheckSettings, HitBlocks, NoHitsError, TriggerSettings, process_hits
from analysis.stiffness import ImpactStiffness, StiffnessSettings, impact_stiffness
from analysis.trend import (
    StiffnessTrend,
    VibrationChange,
    VibrationPoint,
    stiffness_trend,
    vibration_change,
    window_mean,
)
from analysis.vibration import SignalVibration, defect_lines, vibration_metrics
from rigsim.errors import AnalysisError, BadFileError, ConfigError, RigError
from rigsim.version import SOFTWARE

FORMAT = "rig-analysis"
FORMAT_VERSION = 1
Callback = Callable[[float, str], None]


@dataclass(frozen=True)
class AnalysisSettings:
    """Every choice of the analysis, with the defaults ``rig analyze`` uses."""

    band_Hz: tuple[float, float] = (5.0, 2000.0)
    estimator: str = "H1"
    trigger: TriggerSettings = TriggerSettings()
    checks: CheckSettings = CheckSettings()
    exponential_end_value: float = 0.01
    force_taper_s: float = 0.0005
    coherence_min: float = 0.9
    n_bootstrap: int = 200
    seed: int = 0
    velocity_band_Hz: tuple[float, float] = (10.0, 1000.0)
    zone_boundaries_m_per_s: tuple[float, float, float] | None = None
    chunk_samples: int = 1 << 19      # 2 MB float32, one block of analysis.vibration's pass
    from_C: float | None = None
    to_C: float | None = None

    def check(self) -> None:
        lo, hi = self.band_Hz
        if not (0 <= lo < hi):
            raise ConfigError(f"band {lo:g},{hi:g} Hz: need 0 <= LO < HI")
        if self.estimator not in ("H1", "H2"):
            raise ConfigError(f"estimator {self.estimator!r}: use H1 or H2")
        if not 0 < self.exponential_end_value <= 1:
            raise ConfigError(f"exponential window end value {self.exponential_end_value}: "
                              "must be in (0, 1]")


@dataclass
class ImpactRunResult:
    force_signal: str | None = None
    response_signal: str | None = None
    response_unit: str = ""
    blocks: HitBlocks | None = None
    stiffness: ImpactStiffness | None = None
    no_hits: bool = False          # the force record was searched and holds no hit


@dataclass
class VibrationSignalResult:
    role: str
    unit: str
    metrics: SignalVibration | None


@dataclass
class RunResult:
    run_id: str
    kind: str
    temperature_C: float | None
    speed_rpm: float
    warnings: list[str] = field(default_factory=list)
    impact: ImpactRunResult | None = None
    vibration: dict[str, VibrationSignalResult] | None = None
    defect_frequencies_Hz: dict[str, float] | None = None


@dataclass
class SessionResult:
    session: str
    runs: list[RunResult]
    stiffness_trend: StiffnessTrend | None
    vibration_change: list[VibrationChange]
    settings: AnalysisSettings
    warnings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of SCHEMA.md section 2."""
        out: dict[str, Any] = {"format": FORMAT, "format_version": FORMAT_VERSION,
                               "session": self.session, "software": SOFTWARE,
                               "runs": [_run_dict(r, self.settings) for r in self.runs]}
        t = self.stiffness_trend
        out["stiffness_trend"] = None if t is None else {
            "slope_N_per_m_per_C": t.slope_N_per_m_per_C,
            "slope_ci95": list(t.slope_ci95) if t.slope_ci95 else None,
            "intercept_N_per_m": t.intercept_N_per_m, "r2": t.r2, "n_points": t.n_points,
            "temperature_range_C": list(t.temperature_range_C), "change_percent": t.change_percent}
        out["vibration_change"] = [
            {"speed_rpm": c.speed_rpm, "signal": c.signal, "from_C": c.from_C, "to_C": c.to_C,
             "rms_change_percent": c.rms_change_percent,
             "peak_to_peak_change_percent": c.peak_to_peak_change_percent}
            for c in self.vibration_change]
        if self.warnings:
            out["warnings"] = list(self.warnings)
        return _finite(out)

    # ---- tables -------------------------------------------------------------------------------
    def runs_table(self) -> list[dict[str, Any]]:
        """One row per run: the scalar fields of its JSON entry (vibration signals apart)."""
        rows = []
        for r in self.to_dict()["runs"]:
            row = {k: v for k, v in r.items() if k not in ("rejected", "signals", "warnings",
                                                            "windows", "defect_frequencies_Hz")}
            for key in ("band_Hz", "static_stiffness_ci95_N_per_m", "static_fit_band_Hz"):
                if key in row:
                    pair = row.pop(key) or [None, None]
                    row[f"{key}_lo"], row[f"{key}_hi"] = pair
            row["warnings"] = "; ".join(r.get("warnings", []))
            rows.append(row)
        return rows

    def hits_table(self) -> list[dict[str, Any]]:
        """One row per hit of every impact run, accepted or not."""
        rows = []
        for r in self.runs:
            if r.impact is None or r.impact.blocks is None:
                continue
            for h in r.impact.blocks.hits:
                rows.append({"run_id": r.run_id, "hit": h.hit, "t_s": h.t_s,
                             "peak_force_N": h.peak_force_N, "accepted": h.accepted,
                             "reason": h.reason or "", "detail": h.detail,
                             "double_hit_ratio": h.double_hit_ratio,
                             "force_drop_dB": h.force_drop_dB, "decay_ratio": h.decay_ratio})
        return rows

    def vibration_table(self) -> list[dict[str, Any]]:
        """One row per signal of every vibration run."""
        rows = []
        for r in self.to_dict()["runs"]:
            for name, values in (r.get("signals") or {}).items():
                rows.append({"run_id": r["run_id"], "temperature_C": r["temperature_C"],
                             "speed_rpm": r["speed_rpm"], "signal": name, **values})
        return rows


# =============================================================================================
# Orchestration
# =============================================================================================

def analyze_session(path: str | os.PathLike, settings: AnalysisSettings = AnalysisSettings(),
                    callback: Callback | None = None) -> SessionResult:
    """Analyse every run of a session file (read-only); see the module doc."""
    from daq.store import open_session

    settings.check()
    report = callback or (lambda fraction, message: None)
    path = Path(path)
    with open_session(path) as session:
        warnings = list(session.warnings)
        runs = session.runs
        results = []
        for i, run in enumerate(runs):
            def sub(fraction: float, message: str, i=i, run=run) -> None:
                report((i + fraction) / max(len(runs), 1), f"{run.run_id} {message}".strip())

            sub(0.0, run.kind)
            results.append(_analyze_run(session, run, settings, sub))
        bearing = str(session.attrs.get("bearing", ""))
    if not runs:
        warnings.append(f"{path.name}: the session holds no runs")
    if not any(r.kind == "impact" for r in results) and runs:
        warnings.append(f"{path.name}: no impact runs: no stiffness computed")
    for r in results:
        if r.vibration is not None:
            r.defect_frequencies_Hz, why = defect_lines(bearing, r.speed_rpm)
            if why and r.speed_rpm > 0:
                r.warnings.append(why)
    trend, trend_warning = _stiffness_trend(results)
    if trend_warning and any(r.kind == "impact" for r in results):
        warnings.append(trend_warning)
    changes = vibration_change(_vibration_points(results), from_C=settings.from_C, to_C=settings.to_C)
    report(1.0, "done")
    return SessionResult(session=path.name, runs=results, stiffness_trend=trend,
                         vibration_change=changes, settings=settings, warnings=warnings)


def _analyze_run(session, run, settings: AnalysisSettings, callback: Callback) -> RunResult:
    result = RunResult(run_id=run.run_id, kind=run.kind, temperature_C=None,
                       speed_rpm=float(run.speed_rpm) if math.isfinite(run.speed_rpm) else 0.0)
    result.temperature_C = _run_temperature(session, run, settings, result.warnings)
    try:
        if run.kind == "impact":
            result.impact = _analyze_impact(run, settings, result.warnings)
        elif run.kind == "vibration":
            result.vibration = _analyze_vibration(run, settings, result.warnings, callback)
    except RigError as exc:  # a run that cannot be analysed must not stop the others
        result.warnings.append(f"{run.run_id}: {exc}")
    return result


def _run_temperature(session, run, settings: AnalysisSettings, warnings: list[str]) -> float | None:
    means = []
    for sig in run.signals_by_role("bearing_temperature"):
        if len(sig) == 0:
            continue
        total, n = 0.0, 0
        for _, x in sig.iter_chunks(settings.chunk_samples):
            good = np.isfinite(x)
            total += float(np.sum(x[good], dtype=np.float64))
            n += int(good.sum())
        if n:
            means.append(total / n)
    if not means:
        for name in session.series_by_role("bearing_temperature"):
            t, v = session.series_arrays(name)
            try:
                means.append(window_mean(t, v, run.t_start_s, run.t_end_s))
            except AnalysisError as exc:
                warnings.append(f"{run.run_id}: bearing temperature series {name!r}: {exc}")
    if not means:
        warnings.append(f"{run.run_id}: no bearing temperature signal or series over the run: "
                        "temperature_C is null")
        return None
    return float(np.mean(means))


def _pick_response(run, force) -> tuple[Any, list[str]]:
    notes = []
    displacements = run.signals_by_role("displacement")
    for sig in displacements:
        if sig.location == force.location and sig.direction == force.direction:
            return sig, notes
    if displacements:
        notes.append(f"{run.run_id}: no displacement at the hammer's location "
                     f"{force.location!r}/{force.direction!r}; using {displacements[0].name!r}")
        return displacements[0], notes
    accelerations = run.signals_by_role("acceleration")
    if accelerations:
        return accelerations[0], notes
    return None, notes


def _analyze_impact(run, settings: AnalysisSettings, warnings: list[str]) -> ImpactRunResult:
    from daq.store import FLAG_CLIPPED

    out = ImpactRunResult()
    forces = run.signals_by_role("hammer_force")
    if not forces:
        warnings.append(f"{run.run_id}: impact run without a hammer_force signal: no FRF")
        return out
    force = forces[0]
    if len(forces) > 1:
        warnings.append(f"{run.run_id}: {len(forces)} hammer_force signals; using {force.name!r}")
    response, notes = _pick_response(run, force)
    warnings += notes
    out.force_signal = force.name
    if response is None:
        warnings.append(f"{run.run_id}: impact run without a displacement or acceleration "
                        "signal: no FRF")
        return out
    out.response_signal, out.response_unit = response.name, response.unit
    fs = force.sample_rate_Hz
    if abs(response.sample_rate_Hz - fs) > 1e-9 * fs:
        warnings.append(f"{run.run_id}: force at {fs:g} Hz and response {response.name!r} at "
                        f"{response.sample_rate_Hz:g} Hz: rates differ, no FRF")
        return out
    # align the two channels on session time (sample n at t_first_s + n / fs)
    shift = round((response.t_first_s - force.t_first_s) * fs)
    f_start, x_start = max(0, shift), max(0, -shift)
    n = min(len(force) - f_start, len(response) - x_start)
    if n <= 0:
        warnings.append(f"{run.run_id}: force and response do not overlap in time: no FRF")
        return out
    f = np.asarray(force[f_start:f_start + n], dtype=np.float64)
    x = np.asarray(response[x_start:x_start + n], dtype=np.float64)
    quantity = ROLE_QUANTITY[response.role]
    try:
        blocks = process_hits(
            f, x, fs, band_Hz=settings.band_Hz, force_range=(force.range_min, force.range_max),
            response_range=(response.range_min, response.range_max),
            t_first_s=force.t_first_s + f_start / fs, trigger=settings.trigger,
            checks=settings.checks, exponential_end_value=settings.exponential_end_value,
            taper_s=settings.force_taper_s)
    except AnalysisError as exc:
        out.no_hits = isinstance(exc, NoHitsError)
        warnings.append(f"{run.run_id}: {exc}")
        return out
    for hit in blocks.hits:  # the recorder's own clipping flags count as overload too
        a = hit.trigger_index - blocks.pre_trigger_samples
        b = a + blocks.block_samples
        if (force.flags_in(f_start + a, f_start + b) | response.flags_in(x_start + a, x_start + b)) \
                & FLAG_CLIPPED:
            hit.reject("overload", "the recorder flagged clipped samples in this block")
    out.blocks = blocks
    accepted = blocks.accepted
    if not accepted.any():
        warnings.append(f"{run.run_id}: all {len(blocks.hits)} hits rejected: no FRF")
        return out
    spectra = hit_spectra(blocks.force, blocks.response, fs, response_quantity=quantity)
    stiffness_settings = StiffnessSettings(band_Hz=settings.band_Hz, estimator=settings.estimator,
                                           coherence_min=settings.coherence_min,
                                           n_bootstrap=settings.n_bootstrap, seed=settings.seed)
    out.stiffness = impact_stiffness(spectra, accepted, decay_rate_per_s=blocks.decay_rate_per_s,
                                     settings=stiffness_settings)
    warnings += [f"{run.run_id}: {w}" for w in out.stiffness.warnings]
    return out


#: signals of a vibration run analysed at once, each in its own thread: h5py releases the GIL
#: while it reads and numpy, BLAS, scipy.fft and analysis._kernels while they compute, so on two
#: cores one signal's reading and transforms overlap another's (the metrics of a signal do not
#: depend on it). Worker processes instead of threads measured 3-5 % faster on two cores -- not
#: worth a fork per run, nor the memory of a second interpreter.
VIBRATION_THREADS = 2


def _analyze_vibration(run, settings: AnalysisSettings, warnings: list[str],
                       callback: Callback) -> dict[str, VibrationSignalResult]:
    from daq.store import FLAG_CLIPPED, FLAG_GAP_BEFORE, FLAG_OVERFLOW

    signals = [s for s in run.signals.values() if s.role in ("displacement", "acceleration")]
    if not signals:
        warnings.append(f"{run.run_id}: vibration run without displacement or acceleration signals")
        return {}
    notes: dict[str, list[str]] = {}
    for sig in signals:    # the commit log is read here, in this thread; the workers only read samples
        notes[sig.name] = []
        flags = sig.flags_in(0, len(sig)) if len(sig) else 0
        if flags & (FLAG_GAP_BEFORE | FLAG_OVERFLOW):
            notes[sig.name].append(f"{run.run_id}/{sig.name}: samples were lost during the record "
                                   "(gap/overflow flags); metrics are over the samples kept")
        if flags & FLAG_CLIPPED:
            notes[sig.name].append(f"{run.run_id}/{sig.name}: the recorder flagged clipped samples: "
                                   "peak-to-peak and RMS are lower bounds")
    done = dict.fromkeys(notes, 0.0)     # samples analysed per signal, written by its worker

    def analyse(sig) -> SignalVibration | None:
        n = len(sig)

        def progress(fraction: float, message: str) -> None:
            done[sig.name] = fraction * n

        # one read buffer per signal: each chunk is consumed before the next is read into it
        buffer = np.empty(settings.chunk_samples, sig[:0].dtype)
        try:
            metrics = vibration_metrics(
                (x for _, x in sig.iter_chunks(settings.chunk_samples, out=buffer)), sig.sample_rate_Hz,
                n_samples=n, quantity=sig.role, t_first_s=sig.t_first_s,
                speed_rpm=run.speed_rpm, velocity_band_Hz=settings.velocity_band_Hz,
                zone_boundaries_m_per_s=settings.zone_boundaries_m_per_s,
                callback=progress)
            notes[sig.name] += [f"{run.run_id}/{sig.name}: {w}" for w in metrics.warnings]
        except AnalysisError as exc:
            metrics = None
            notes[sig.name].append(f"{run.run_id}/{sig.name}: {exc}")
        return metrics

    total = sum(len(s) for s in signals) or 1
    with ThreadPoolExecutor(max_workers=min(VIBRATION_THREADS, len(signals))) as pool:
        futures = {sig.name: pool.submit(analyse, sig) for sig in signals}
        pending = set(futures.values())
        while pending:   # progress is reported from this thread only
            _, pending = wait(pending, timeout=0.25)
            busy = [name for name, f in futures.items() if not f.done()]
            callback(sum(done.values()) / total, busy[0] if busy else "")
    out = {}
    for sig in signals:
        metrics = futures[sig.name].result()
        warnings += notes[sig.name]
        out[sig.name] = VibrationSignalResult(role=sig.role, unit=sig.unit, metrics=metrics)
    return out


def _stiffness_trend(results: list[RunResult]) -> tuple[StiffnessTrend | None, str | None]:
    T, k = [], []
    for r in results:
        s = r.impact.stiffness if r.impact else None
        if s is not None and s.static is not None and r.temperature_C is not None:
            T.append(r.temperature_C)
            k.append(s.static.stiffness_N_per_m)
    try:
        trend = stiffness_trend(T, k)
    except AnalysisError as exc:
        return None, f"stiffness_trend is null: {exc}"
    if trend.slope_ci95 is None:
        return trend, "stiffness_trend slope_ci95 is null: the interval needs at least 3 runs"
    return trend, None


def _vibration_points(results: list[RunResult]) -> list[VibrationPoint]:
    points = []
    for r in results:
        if r.vibration is None or r.temperature_C is None:
            continue
        for name, v in r.vibration.items():
            if v.metrics is not None:
                points.append(VibrationPoint(r.speed_rpm, name, r.temperature_C, v.metrics.rms,
                                             v.metrics.peak_to_peak))
    return points


# =============================================================================================
# The JSON entries
# =============================================================================================

def velocity_key(band_Hz: tuple[float, float]) -> str:
    return f"velocity_rms_{band_Hz[0]:g}_{band_Hz[1]:g}Hz_m_per_s"


def _run_dict(r: RunResult, settings: AnalysisSettings) -> dict[str, Any]:
    d: dict[str, Any] = {"run_id": r.run_id, "kind": r.kind, "temperature_C": r.temperature_C,
                         "speed_rpm": r.speed_rpm}
    if r.kind == "impact":
        d.update(_impact_dict(r.impact or ImpactRunResult(), settings))
    elif r.kind == "vibration":
        signals = {}
        for name, v in (r.vibration or {}).items():
            m = v.metrics
            entry = {"role": v.role, "unit": v.unit, "rms": m.rms if m else None,
                     "peak_to_peak": m.peak_to_peak if m else None}
            if v.role == "acceleration":
                entry[velocity_key(settings.velocity_band_Hz)] = m.velocity_rms_m_per_s if m else None
                if settings.zone_boundaries_m_per_s is not None:
                    entry["velocity_zone"] = m.velocity_zone if m else None
            entry["one_x_amplitude"] = m.one_x_amplitude if m else None
            entry["one_x_phase_deg"] = m.one_x_phase_deg if m else None
            signals[name] = entry
        d["signals"] = signals
        d["defect_frequencies_Hz"] = r.defect_frequencies_Hz
    if r.warnings:
        d["warnings"] = list(r.warnings)
    return d


def _impact_dict(imp: ImpactRunResult, settings: AnalysisSettings) -> dict[str, Any]:
    blocks, s = imp.blocks, imp.stiffness
    hits = blocks.hits if blocks else []
    mode = s.first_mode if s else None
    d = {"force_signal": imp.force_signal, "response_signal": imp.response_signal,
         "hits_detected": len(hits) if blocks else (0 if imp.no_hits else None),
         "hits_used": int(sum(h.accepted for h in hits)) if blocks else (0 if imp.no_hits else None),
         "rejected": [{"hit": h.hit, "reason": h.reason, "detail": h.detail}
                      for h in hits if not h.accepted],
         "estimator": settings.estimator,
         "coherence_min": s.coherence_min if s else None,
         "band_Hz": list(s.band_Hz) if s else list(settings.band_Hz),
         "static_stiffness_N_per_m": s.static.stiffness_N_per_m if s and s.static else None,
         "static_stiffness_ci95_N_per_m": list(s.static_ci95_N_per_m)
         if s and s.static_ci95_N_per_m else None,
         "natural_frequency_Hz": mode.natural_frequency_Hz if mode else None,
         "damping_ratio": mode.damping_ratio if mode else None,
         "modal_stiffness_N_per_m": mode.modal_stiffness_N_per_m if mode else None,
         "min_dynamic_stiffness_N_per_m": s.min_dynamic_stiffness_N_per_m if s else None,
         "static_fit_band_Hz": list(s.static.band_Hz) if s and s.static else None,
         "static_stiffness_modal_sum_N_per_m": s.modal.static_stiffness_N_per_m
         if s and s.modal else None,
         "damping_ratio_uncorrected": mode.damping_ratio_uncorrected if mode else None,
         "windows": None if blocks is None else {
             "force": f"rectangular over the pulse, {1e3 * settings.force_taper_s:g} ms "
                      "half-cosine tapers, after removing the pre-trigger offset",
             "exponential_decay_rate_per_s": blocks.decay_rate_per_s,
             "block_samples": blocks.block_samples,
             "pre_trigger_samples": blocks.pre_trigger_samples}}
    return d


def _finite(value: Any) -> Any:
    """NaN and infinities become None (JSON has no NaN); numpy scalars become Python ones."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


# =============================================================================================
# Files out
# =============================================================================================

def write_json(result: SessionResult, path: str | os.PathLike) -> None:
    import json
    Path(path).write_text(json.dumps(result.to_dict(), indent=2, allow_nan=False) + "\n")


def write_csv(result: SessionResult, directory: str | os.PathLike) -> list[Path]:
    """``<session>_runs.csv``, ``<session>_hits.csv`` and ``<session>_vibration.csv``."""
    import pandas as pd
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    stem = Path(result.session).stem
    written = []
    for name, rows in (("runs", result.runs_table()), ("hits", result.hits_table()),
                       ("vibration", result.vibration_table())):
        out = directory / f"{stem}_{name}.csv"
        pd.DataFrame(rows).to_csv(out, index=False)
        written.append(out)
    return written


def write_uff(result: SessionResult, directory: str | os.PathLike) -> list[Path]:
    """One UFF file per impact run: dataset 164 (SI units), then dataset 58 of the averaged
    receptance (m/N, the chosen estimator) and of its coherence."""
    try:
        import pyuff
    except ImportError:
        raise ConfigError("UFF export needs pyuff: pip install 'bearing-rig[uff]'") from None
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for r in result.runs:
        s = r.impact.stiffness if r.impact else None
        if s is None:
            continue
        frf: FRF = s.frf
        f = frf.frequencies_Hz
        keep = f > 0   # the DC bin of an impact FRF is not data
        H = frf.estimate(result.settings.estimator)[keep]
        out = directory / f"{Path(result.session).stem}_{r.run_id}.uff"
        if out.exists():
            out.unlink()
        uff = pyuff.UFF(str(out))
        uff.write_sets(pyuff.prepare_164(units_code=1, units_description="SI", temp_mode=1,
                                         length=1.0, force=1.0, temp=1.0, temp_offset=273.15),
                       mode="add")
        common = dict(binary=0, rsp_node=1, rsp_dir=1, ref_node=1, ref_dir=1,
                      rsp_ent_name=r.impact.response_signal or "response",
                      ref_ent_name=r.impact.force_signal or "force", abscissa_spacing=1,
                      abscissa_spec_data_type=18, abscissa_len_unit_exp=0,
                      abscissa_force_unit_exp=0, abscissa_temp_unit_exp=0,
                      abscissa_axis_units_lab="Hz", x=f[keep])
        title = f"{result.session} {r.run_id} T={r.temperature_C} C"
        uff.write_sets(pyuff.prepare_58(
            func_type=4, id1=f"receptance {result.settings.estimator}", id2=title,
            data=H.astype(complex), ordinate_spec_data_type=8, ordinate_len_unit_exp=1,
            ordinate_force_unit_exp=0, ordinate_temp_unit_exp=0, ordinate_axis_units_lab="m",
            orddenom_spec_data_type=13, orddenom_len_unit_exp=0, orddenom_force_unit_exp=1,
            orddenom_temp_unit_exp=0, orddenom_axis_units_lab="N", **common), mode="add")
        uff.write_sets(pyuff.prepare_58(
            func_type=6, id1="coherence", id2=title, data=frf.coherence[keep].astype(float),
            ordinate_spec_data_type=0, ordinate_len_unit_exp=0, ordinate_force_unit_exp=0,
            ordinate_temp_unit_exp=0, ordinate_axis_units_lab="-", orddenom_spec_data_type=0,
            orddenom_len_unit_exp=0, orddenom_force_unit_exp=0, orddenom_temp_unit_exp=0,
            orddenom_axis_units_lab="", **common), mode="add")
        written.append(out)
    return written


# =============================================================================================
# Many sessions
# =============================================================================================

def session_paths(inputs: Sequence[str | os.PathLike]) -> list[Path]:
    """Files as given, folders expanded to their ``*.h5`` files (sorted); BadFileError if none."""
    paths: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found = sorted(p.glob("*.h5"))
            if not found:
                raise BadFileError(f"{p}: folder holds no *.h5 session files")
            paths += found
        else:
            paths.append(p)
    if not paths:
        raise BadFileError("no session files given")
    return paths


def _analyze_one(path: Path, settings: AnalysisSettings,
                 callback: Callback | None = None) -> SessionResult | RigError:
    try:
        return analyze_session(path, settings, callback)
    except RigError as exc:   # returned, so one bad file does not lose the others' results
        return exc


def analyze_sessions(paths: Sequence[Path], settings: AnalysisSettings = AnalysisSettings(), *,
                     jobs: int = 1, callback: Callback | None = None,
                     ) -> list[SessionResult | RigError]:
    """:func:`analyze_session` of every path, in ``jobs`` processes; results in input order, a
    RigError in place of a session that could not be analysed."""
    report = callback or (lambda fraction, message: None)
    n = len(paths)
    if jobs <= 1 or n == 1:
        return [_analyze_one(p, settings, lambda fr, msg, i=i: report((i + fr) / n, msg))
                for i, p in enumerate(paths)]
    results: list[SessionResult | RigError | None] = [None] * n
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = {pool.submit(_analyze_one, p, settings): i for i, p in enumerate(paths)}
        for done, future in enumerate(as_completed(futures)):
            results[futures[future]] = future.result()
            report((done + 1) / n, paths[futures[future]].name)
    return results  # type: ignore[return-value]


def with_options(settings: AnalysisSettings, **changes: Any) -> AnalysisSettings:
    """A copy of the settings with some fields changed (None values are ignored)."""
    return replace(settings, **{k: v for k, v in changes.items() if v is not None})
