"""The report: an analysed session held against the model and the paper, as one HTML file.

:func:`build_report` turns :class:`ReportInputs` -- the analysis result of SCHEMA.md section 2,
and what else is at hand (the session's attributes, FRF arrays and spectra recomputed from the
session, the model fit of :mod:`analysis.fit`, the bearing model, the paper's published figures) --
into a :class:`Report` of sections made of paragraphs, tables and figures. :func:`render_html`
writes it as one self-contained page (figures as base64 PNG, inline CSS, no network); and
:func:`write_pdf` writes the same content as a PDF (matplotlib's PdfPages: text, table and figure
pages).

A value the result does not have is shown as "—" beside the warning that says why; nothing is
invented and no ``nan`` is printed.
"""
from __future__ import annotations

import base64
import datetime as _dt
import html
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from analysis import figures as figs
from analysis.datasets import PaperFigure, paper_figures
from analysis.fit import Comparison, Recommendation, vibration_curve, vibration_points
from rigsim.errors import AnalysisError, BadFileError, RigError
from rigsim.version import SOFTWARE

ProgressCallback = Callable[[float, str], None]
DASH = "—"


# ---- what goes in -----------------------------------------------------------------------------

@dataclass
class SessionInfo:
    """The session file's identity (SCHEMA.md 1.1), as far as it is known."""

    path: str
    bearing: str | None = None
    created_utc: str | None = None
    software: str | None = None
    session_uuid: str | None = None
    exit_status: str | None = None
    reason: str | None = None
    rig: dict = field(default_factory=dict)
    plan: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    span_s: float | None = None              # session time of the last run's end


@dataclass
class ImpactDetail:
    """Arrays of one impact run that the result JSON does not carry, recomputed from the session."""

    run_id: str
    hit_t_s: np.ndarray
    hit_peak_N: np.ndarray
    verdicts: list[str]                        # "accepted" or the rejection reason, per hit
    frequencies_Hz: np.ndarray | None = None
    receptance_m_per_N: np.ndarray | None = None
    coherence: np.ndarray | None = None
    force_t_s: np.ndarray | None = None        # the force trace (decimated for drawing)
    force_N: np.ndarray | None = None


@dataclass
class Spectrum:
    """An amplitude spectrum of one vibration signal with the bearing's defect lines."""

    run_id: str
    signal: str
    unit: str
    speed_rpm: float
    temperature_C: float | None
    frequencies_Hz: np.ndarray
    amplitude: np.ndarray
    defect_lines_Hz: dict[str, float]


@dataclass
class BearingModelView:
    """The bearing model at the session's preload and speeds: a figure and/or its table rows."""

    caption: str
    figure: object | None = None                # matplotlib Figure
    records: list[dict] = field(default_factory=list)   # SCHEMA section 3 rows
    warnings: list[str] = field(default_factory=list)
    rig_caption: str = ""                       # the rig's own preload arrangement at standstill
    rig_figure: object | None = None
    rig_records: list[dict] = field(default_factory=list)


@dataclass
class ReportInputs:
    result: dict
    session: SessionInfo | None = None
    comparison: Comparison | None = None
    impact: dict[str, ImpactDetail] = field(default_factory=dict)
    spectra: list[Spectrum] = field(default_factory=list)
    bearing_model: BearingModelView | None = None
    paper_model: dict[str, float | None] = field(default_factory=dict)  # compare key -> value
    paper: dict[str, PaperFigure] | None = None
    recommendations: list[Recommendation] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)     # from gathering the inputs
    rig_summary: list[tuple[str, str]] = field(default_factory=list)   # (item, value) rows


# ---- what comes out ---------------------------------------------------------------------------

@dataclass
class Table:
    caption: str
    columns: list[str]
    rows: list[list[str]]


@dataclass
class ReportFigure:
    caption: str
    figure: object                              # matplotlib Figure
    _png: bytes | None = field(default=None, repr=False)

    @property
    def png(self) -> bytes:
        if self._png is None:
            self._png = figs.png_bytes(self.figure)
        return self._png


@dataclass
class Notice:
    """Warnings shown where they apply."""

    lines: list[str]


@dataclass
class Section:
    title: str
    key: str
    blocks: list = field(default_factory=list)   # str (paragraph) | Table | ReportFigure | Notice
    level: int = 2


@dataclass
class Report:
    title: str
    generated_utc: str
    sections: list[Section]
    warnings: list[str]

    @property
    def figures(self) -> list[ReportFigure]:
        return [b for s in self.sections for b in s.blocks if isinstance(b, ReportFigure)]

    @property
    def tables(self) -> list[Table]:
        return [b for s in self.sections for b in s.blocks if isinstance(b, Table)]


# ---- formatting ---------------------------------------------------------------------------

def fmt(value, digits: int = 4, unit: str = "") -> str:
    """A number for a table cell: ``DASH`` for None or non-finite, else ``digits`` significant."""
    if value is None or isinstance(value, bool):
        return DASH if value is None else str(value)
    if isinstance(value, (int, np.integer)):
        text = str(int(value))
    else:
        value = float(value)
        if not math.isfinite(value):
            return DASH
        text = f"{value:.{digits}g}"
    return f"{text} {unit}".rstrip() if unit else text


def fmt_interval(ci, digits: int = 4) -> str:
    if ci is None or len(ci) != 2:
        return DASH
    return f"{fmt(ci[0], digits)} to {fmt(ci[1], digits)}"


def _pct(value, digits: int = 3) -> str:
    return DASH if value is None or not math.isfinite(value) else f"{value:+.{digits}g} %"


# ---- building -----------------------------------------------------------------------------

def build_report(inputs: ReportInputs, *, progress: ProgressCallback | None = None) -> Report:
    """All sections of the report from the inputs at hand (figures are drawn here)."""
    result = inputs.result
    paper = paper_figures() if inputs.paper is None else inputs.paper
    builders = [
        ("summary", lambda: _summary(inputs)),
        ("impact runs", lambda: _impact_sections(inputs)),
        ("stiffness", lambda: [_stiffness_section(inputs)]),
        ("vibration", lambda: _vibration_sections(inputs)),
        ("bearing model", lambda: [_bearing_model_section(inputs)]),
        ("paper", lambda: [_paper_section(inputs, paper)]),
        ("recommendations", lambda: [_recommendation_section(inputs)] if inputs.recommendations
         else []),
    ]
    sections: list[Section] = []
    for i, (name, build) in enumerate(builders):
        if progress:
            progress(i / len(builders), f"report: {name}")
        built = build()
        sections.extend(built if isinstance(built, list) else [built])
    warnings = _all_warnings(inputs)
    sections.append(Section("All warnings", "warnings",
                            [Notice(warnings)] if warnings else ["No warnings."]))
    if progress:
        progress(1.0, "report built")
    title = f"Bearing rig report: {Path(str(result.get('session', 'session'))).name}"
    now = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    return Report(title, now, sections, warnings)


def _all_warnings(inputs: ReportInputs) -> list[str]:
    seen: dict[str, None] = {}
    sources: list[Iterable[str]] = [inputs.warnings, inputs.result.get("warnings") or []]
    if inputs.session is not None:
        sources.append(inputs.session.warnings)
    for run in inputs.result.get("runs", []):
        run_id = str(run.get("run_id", "?"))
        sources.append(w if str(w).startswith(run_id) else f"{run_id}: {w}"
                       for w in run.get("warnings") or [])
    if inputs.comparison is not None:
        sources.append(inputs.comparison.warnings)
    if inputs.bearing_model is not None:
        sources.append(inputs.bearing_model.warnings)
    for r in inputs.recommendations:
        sources.append(r.warnings)
    for source in sources:
        for w in source:
            seen.setdefault(str(w), None)
    return list(seen)


def _summary(inputs: ReportInputs) -> Section:
    result, session = inputs.result, inputs.session
    runs = result.get("runs", [])
    kinds = {k: sum(1 for r in runs if r.get("kind") == k) for k in ("impact", "vibration", "soak")}
    temps = [r["temperature_C"] for r in runs if r.get("temperature_C") is not None]
    speeds = sorted({float(r.get("speed_rpm") or 0) for r in runs if r.get("kind") == "vibration"})
    plan = session.plan if session else {}
    rows = [
        ["session file", str(session.path if session else result.get("session", DASH))],
        ["bearing", (session.bearing if session and session.bearing else
                     result.get("bearing") or DASH)],
        ["session created (UTC)", session.created_utc if session and session.created_utc else DASH],
        ["recording span (session time)", f"{session.span_s / 3600:.2f} h"
         if session and session.span_s is not None else DASH],
        ["session uuid", session.session_uuid if session and session.session_uuid else DASH],
        ["exit status", (session.exit_status or "absent (the recorder did not close the file)")
         if session else DASH],
        ["recorded with", session.software if session and session.software else DASH],
        ["analysed with", str(result.get("software") or DASH)],
        ["report by", SOFTWARE],
        ["runs", (f"{len(runs)}: {kinds['impact']} impact, {kinds['vibration']} vibration, "
                 f"{kinds['soak']} soak")],
        ["bearing temperatures", f"{fmt(min(temps), 4)} to {fmt(max(temps), 4)} °C"
         if temps else DASH],
        ["speeds of the vibration runs", ", ".join(f"{s:g} rpm" for s in speeds) or DASH],
        ["plan", _plan_text(plan) if plan else DASH],
    ]
    if session and session.reason:
        rows.insert(5, ["reason", session.reason])
    blocks: list = [Table("Session", ["item", "value"], rows)]
    if inputs.rig_summary:
        blocks.append(Table("Rig", ["item", "value"], [list(r) for r in inputs.rig_summary]))
    missing = [r[0] for r in rows if r[1] == DASH]
    if missing:
        blocks.append(Notice([f"not known from the inputs: {', '.join(missing)}"
                              + ("" if session else " (no session file was available)")]))
    warnings = _all_warnings(inputs)
    blocks.append(f"{len(warnings)} warning(s); all are listed at the end of the report."
                  if warnings else "No warnings.")
    return Section("Summary", "summary", blocks)


def _plan_text(plan: dict) -> str:
    name = plan.get("name") or plan.get("title") or "plan"
    steps = plan.get("steps") or plan.get("step") or []
    setpoints = [s.get("setpoint_C", s.get("temperature_C")) for s in steps if isinstance(s, dict)]
    setpoints = [f"{v:g}" for v in setpoints if isinstance(v, (int, float))]
    text = f"{name}: {len(steps)} steps"
    return text + (f" at {', '.join(setpoints)} °C" if setpoints else "")


# ---- impact runs --------------------------------------------------------------------------

def _impact_sections(inputs: ReportInputs) -> list[Section]:
    runs = [r for r in inputs.result.get("runs", []) if r.get("kind") == "impact"]
    overview = Section("Impact runs", "impact")
    if not runs:
        overview.blocks.append(Notice(["the result has no impact runs"]))
        return [overview]
    overview.blocks.append(Table(
        "Stiffness estimates of every impact run",
        ["run", "T (°C)", "hits used / detected", "static k (N/m)", "95 % interval (N/m)",
         "f1 (Hz)", "ζ1", "modal k (N/m)", "min dynamic k (N/m)", "estimator", "band (Hz)"],
        [[r.get("run_id", DASH), fmt(r.get("temperature_C"), 4),
          f"{fmt(r.get('hits_used'))} / {fmt(r.get('hits_detected'))}",
          fmt(r.get("static_stiffness_N_per_m")), fmt_interval(r.get("static_stiffness_ci95_N_per_m")),
          fmt(r.get("natural_frequency_Hz")), fmt(r.get("damping_ratio"), 3),
          fmt(r.get("modal_stiffness_N_per_m")), fmt(r.get("min_dynamic_stiffness_N_per_m")),
          str(r.get("estimator") or DASH), fmt_interval(r.get("band_Hz"), 4)] for r in runs]))
    null_runs = [f"{r.get('run_id')}: " + "; ".join(r.get("warnings") or ["no reason given"])
                 for r in runs if r.get("static_stiffness_N_per_m") is None]
    if null_runs:
        overview.blocks.append(Notice(null_runs))
    sections = [overview]
    for run in runs:
        sections.append(_impact_run_section(run, inputs.impact.get(run.get("run_id"))))
    return sections


def _impact_run_section(run: dict, detail: ImpactDetail | None) -> Section:
    run_id = run.get("run_id", "?")
    section = Section(f"Impact run {run_id} at {fmt(run.get('temperature_C'), 4)} °C",
                      f"impact-{run_id}", level=3)
    rejected = {int(r["hit"]): r for r in run.get("rejected") or [] if "hit" in r}
    n_hits = run.get("hits_detected") or 0
    if detail is not None:
        verdicts = list(detail.verdicts)
        rows = [[str(i), fmt(t, 6), fmt(p, 4), _verdict_text(v, rejected.get(i))]
                for i, (t, p, v) in enumerate(zip(detail.hit_t_s, detail.hit_peak_N, verdicts))]
    else:
        rows = [[str(i), DASH, DASH,
                 _verdict_text(rejected[i]["reason"] if i in rejected else "accepted",
                               rejected.get(i))] for i in range(int(n_hits))]
    section.blocks.append(Table(f"{run_id}: hits and their verdicts",
                                ["hit", "t (s)", "peak force (N)", "verdict"],
                                rows or [[DASH] * 4]))
    if detail is None:
        section.blocks.append(Notice([(f"{run_id}: hit times, forces and the FRF are not in the "
                                      "result file and no session file was available to "
                                      "recompute them")]))
        return section
    if len(detail.hit_t_s):
        section.blocks.append(ReportFigure(
            f"{run_id}: each hit's peak force at its time, with its verdict (numbers: hit index)",
            figs.hits_figure(detail.force_t_s, detail.force_N, detail.hit_t_s, detail.hit_peak_N,
                             detail.verdicts, f"{run_id}: hits in time")))
    if detail.frequencies_Hz is not None and detail.receptance_m_per_N is not None:
        section.blocks.append(ReportFigure(
            f"{run_id}: averaged receptance ({run.get('estimator') or 'H1'}, "
            f"{fmt(run.get('hits_used'))} hits) with coherence; shaded: analysis band",
            figs.frf_figure(detail.frequencies_Hz, detail.receptance_m_per_N,
                            detail.coherence if detail.coherence is not None
                            else np.full(len(detail.frequencies_Hz), np.nan),
                            run.get("band_Hz"), f"{run_id}: driving-point receptance at the nose",
                            run.get("static_stiffness_N_per_m"))))
    else:
        section.blocks.append(Notice([f"{run_id}: no averaged FRF (no accepted hits)"]))
    return section


def _verdict_text(verdict: str, rejection: dict | None) -> str:
    text = verdict.replace("_", " ")
    detail = (rejection or {}).get("detail")
    return f"{text}: {detail}" if detail else text


# ---- stiffness against temperature ---------------------------------------------------------

def _stiffness_section(inputs: ReportInputs) -> Section:
    section = Section("Stiffness against temperature", "stiffness")
    trend = inputs.result.get("stiffness_trend") or {}
    section.blocks.append(Table("Linear trend of the measured static stiffness (rig analyze)",
                                ["quantity", "value"], [
        ["slope (N/m per °C)", fmt(trend.get("slope_N_per_m_per_C"))],
        ["slope 95 % interval (N/m per °C)", fmt_interval(trend.get("slope_ci95"))],
        ["intercept at 0 °C (N/m)", fmt(trend.get("intercept_N_per_m"))],
        ["r²", fmt(trend.get("r2"), 4)],
        ["points", fmt(trend.get("n_points"))],
        ["temperature range (°C)", fmt_interval(trend.get("temperature_range_C"))],
        ["change over the range", _pct(trend.get("change_percent"))],
    ]))
    if not trend or trend.get("slope_N_per_m_per_C") is None:
        section.blocks.append(Notice([("the result has no stiffness trend (fewer than two impact "
                                      "runs with a stiffness)")]))
    comparison = inputs.comparison
    if comparison is None:
        reasons = [w for w in inputs.warnings if "fit" in w or "rig description" in w]
        section.blocks.append(Notice(["no model fit"] + reasons))
        points = _measured_points(inputs.result)
        if points[0].size:
            section.blocks.append(ReportFigure(
                "Measured static stiffness against bearing temperature (95 % intervals)",
                figs.stiffness_trend_figure(*points, {}, None, None,
                                            "Static stiffness at the nose")))
        return section
    section.blocks.append(f"Verdict: {comparison.verdict}.")
    section.blocks.append(_explanations_table(comparison))
    section.blocks.append(_parameters_table(comparison))
    section.blocks.append(_trend_figure(inputs, comparison))
    section.blocks.append(ReportFigure(
        "Normalised residuals of each explanation",
        figs.residuals_figure(comparison.data.temperature_C,
                              {f.name: f.normalized_residuals for f in comparison.fits})))
    section.blocks.append(Table(
        "Residuals (measured - model, N/m) per impact run",
        ["run", "T (°C)", "measured (N/m)", "σ (N/m)"] + [f.name for f in comparison.fits],
        [[run_id, fmt(t, 4), fmt(k), fmt(s, 3)] + [fmt(f.residuals_N_per_m[i], 3)
                                                   for f in comparison.fits]
         for i, (run_id, t, k, s) in enumerate(zip(comparison.data.run_ids,
                                                     comparison.data.temperature_C,
                                                     comparison.data.stiffness_N_per_m,
                                                     comparison.data.sigma_N_per_m))]))
    fit_warnings = list(comparison.warnings)
    if fit_warnings:
        section.blocks.append(Notice(fit_warnings))
    return section


def _measured_points(result: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rows = [(r["temperature_C"], r["static_stiffness_N_per_m"],
             r.get("static_stiffness_ci95_N_per_m") or [np.nan, np.nan])
            for r in result.get("runs", []) if r.get("kind") == "impact"
            and r.get("temperature_C") is not None and r.get("static_stiffness_N_per_m") is not None]
    if not rows:
        return np.zeros(0), np.zeros(0), np.zeros((0, 2))
    t, k, ci = zip(*rows)
    ci = np.array([[np.nan if c is None else c for c in pair] for pair in ci], dtype=float)
    return np.array(t, dtype=float), np.array(k, dtype=float), ci


def _explanations_table(comparison: Comparison) -> Table:
    rows = []
    for f in comparison.fits:
        rows.append([f.name + (" (preferred)" if f.name == comparison.preferred else ""),
                     f.description, str(len(f.free_names)), fmt(f.chi2, 4), str(f.dof),
                     fmt(f.reduced_chi2, 3), fmt(f.p_value, 3), fmt(f.aicc, 4)])
    return Table("Competing explanations of the stiffness trend, best first (AICc)",
                 ["explanation", "what it assumes", "free parameters", "χ²", "dof", "χ²/dof",
                  "p", "AICc"], rows)


def _parameters_table(comparison: Comparison) -> Table:
    rows = []
    for f in comparison.fits:
        for p in f.parameters:
            rows.append([f.name, p.label or p.name, p.unit, fmt(p.value, 5),
                         fmt_interval(p.ci95, 4) if p.free else DASH,
                         "fitted" if p.free else f"held: {p.note}"])
    return Table("Fitted parameters with 95 % intervals (t quantile, covariance scaled by the "
                 "residual variance)", ["explanation", "parameter", "unit", "value",
                                        "95 % interval", "status"], rows)


def _trend_figure(inputs: ReportInputs, comparison: Comparison) -> ReportFigure:
    t_meas, k_meas, ci = _measured_points(inputs.result)
    data = comparison.data
    lo, hi = float(np.min(data.temperature_C)), float(np.max(data.temperature_C))
    pad = 0.05 * max(hi - lo, 1.0)
    grid = np.linspace(lo - pad, hi + pad, 81)
    curves = {}
    for f in comparison.fits:
        curves[f.name] = (grid, f.predict(grid), f"{f.name} (χ²/dof {fmt(f.reduced_chi2, 3)})")
    bands = []
    for name in dict.fromkeys(["linear", comparison.preferred]):     # the preferred on top
        if name is not None and any(f.name == name for f in comparison.fits):
            chosen = comparison.fit(name)
            _, lower, upper = chosen.band(grid)
            bands.append((grid, lower, upper, f"{name}: 95 % band"))
    paper_line = None
    slope = (paper_figures().get("stiffness_slope") if inputs.paper is None
             else inputs.paper.get("stiffness_slope"))
    if slope is not None and data.n:
        # the paper's slope drawn through this session's line at the coldest run: compares slopes
        anchor = comparison.fit("linear").predict([lo])[0] if any(
            f.name == "linear" for f in comparison.fits) else data.stiffness_N_per_m[0]
        paper_line = (grid, anchor + slope.value * (grid - lo),
                      f"paper's slope {slope.value:.3g} N/m/°C")
    if not t_meas.size:
        t_meas, k_meas = data.temperature_C, data.stiffness_N_per_m
        ci = np.column_stack([k_meas - 1.96 * data.sigma_N_per_m, k_meas + 1.96 * data.sigma_N_per_m])
    return ReportFigure(
        "Static stiffness against bearing temperature: measured (95 % intervals), the fitted "
        "explanations, the 95 % bands of the preferred one and of the straight line, and the "
        "paper's slope for comparison",
        figs.stiffness_trend_figure(t_meas, k_meas, ci, curves, bands, paper_line,
                                    "Static stiffness at the nose against bearing temperature"))


# ---- vibration ------------------------------------------------------------------------------

def _vibration_sections(inputs: ReportInputs) -> list[Section]:
    result = inputs.result
    section = Section("Vibration against temperature", "vibration")
    points = vibration_points(result)
    if not points:
        section.blocks.append(Notice(["the result has no vibration runs"]))
        return [section]
    section.blocks.append(Table(
        "RMS and peak-to-peak of every signal of every vibration run",
        ["run", "T (°C)", "speed (rpm)", "signal", "role", "unit", "RMS", "peak-to-peak",
         "velocity RMS 10-1000 Hz (m/s)"],
        [[p.run_id, fmt(p.temperature_C, 4), fmt(p.speed_rpm, 6), p.signal, p.role, p.unit,
          fmt(p.rms), fmt(p.peak_to_peak),
          fmt(_velocity(result, p.run_id, p.signal)) if p.role == "acceleration"
          else "n/a (not an acceleration)"]
         for p in points]))
    signals = {}
    for signal in dict.fromkeys(p.signal for p in points):
        chosen = [p for p in points if p.signal == signal]
        curves = {}
        for speed in sorted({p.speed_rpm for p in chosen}):
            group = [p for p in chosen if p.speed_rpm == speed]
            t_rms, rms = vibration_curve(group, "rms")
            t_p2p, p2p = vibration_curve(group, "peak_to_peak")
            if len(t_rms) and np.array_equal(t_rms, t_p2p):
                curves[speed] = (t_rms, rms, p2p)
        if curves:
            signals[signal] = (chosen[0].unit, curves)
    if signals:
        section.blocks.append(ReportFigure(
            "RMS and peak-to-peak of every signal against bearing temperature, one line per speed",
            figs.vibration_trend_figure(signals)))
    changes = result.get("vibration_change") or []
    section.blocks.append(Table(
        "Vibration change between temperatures (rig analyze)",
        ["speed (rpm)", "signal", "from (°C)", "to (°C)", "RMS change", "peak-to-peak change"],
        [[fmt(c.get("speed_rpm"), 6), str(c.get("signal", DASH)), fmt(c.get("from_C"), 4),
          fmt(c.get("to_C"), 4), _pct(c.get("rms_change_percent")),
          _pct(c.get("peak_to_peak_change_percent"))] for c in changes]
        or [[DASH] * 6]))
    if not changes:
        section.blocks.append(Notice([("the result has no vibration change (needs vibration runs "
                                      "at two temperatures and one speed)")]))
    sections = [section]
    spectra = Section("Spectra with the bearing's defect lines", "spectra", level=3)
    if inputs.spectra:
        for speed in sorted({sp.speed_rpm for sp in inputs.spectra}):
            panels = []
            at_speed = [sp for sp in inputs.spectra if sp.speed_rpm == speed]
            for signal in dict.fromkeys(sp.signal for sp in at_speed):
                group = sorted((sp for sp in at_speed if sp.signal == signal),
                               key=lambda sp: -math.inf if sp.temperature_C is None
                               else sp.temperature_C)
                shown = [group[i] for i in sorted({0, len(group) // 2, len(group) - 1})]
                panels.append((signal, shown[0].unit,
                               [(f"{fmt(sp.temperature_C, 3)} °C ({sp.run_id})",
                                 sp.frequencies_Hz, sp.amplitude) for sp in shown]))
            f_top = min(float(np.max(at_speed[0].frequencies_Hz)), 4000.0)
            spectra.blocks.append(ReportFigure(
                f"Amplitude spectral densities at {speed:g} rpm, a panel per signal, coldest to "
                "warmest run; dashed: shaft, cage, ball pass and ball spin frequencies",
                figs.spectrum_figure(panels, at_speed[0].defect_lines_Hz,
                                     f"Spectra at {speed:g} rpm", f_max_Hz=f_top)))
        keys = list(inputs.spectra[0].defect_lines_Hz)
        rows = []
        for speed in sorted({sp.speed_rpm for sp in inputs.spectra}):
            first = next(sp for sp in inputs.spectra if sp.speed_rpm == speed)
            rows.append([fmt(speed, 6)] + [fmt(first.defect_lines_Hz.get(k)) for k in keys])
        spectra.blocks.append(Table("Defect frequencies (Hz, outer ring fixed)",
                                    ["speed (rpm)"] + [figs.DEFECT_STYLES.get(k, (k,))[0]
                                                       for k in keys], rows))
    else:
        spectra.blocks.append(Notice([("no spectra: the result file does not carry them and no "
                                      "session file was available to compute them")]))
    sections.append(spectra)
    return sections


def _velocity(result: dict, run_id: str, signal: str):
    for run in result.get("runs", []):
        if run.get("run_id") == run_id:
            return ((run.get("signals") or {}).get(signal) or {}).get(
                "velocity_rms_10_1000Hz_m_per_s")
    return None


# ---- the bearing model ----------------------------------------------------------------------

MODEL_COLUMNS = [("speed_rpm", "speed (rpm)", 5), ("delta_T_C", "ΔT (K)", 4),
                 ("preload_mode", "mode", 0), ("preload_N", "preload (N)", 4),
                 ("contact_angle_inner_deg", "α inner (deg)", 4),
                 ("contact_angle_outer_deg", "α outer (deg)", 4),
                 ("contact_load_inner_N", "Q inner (N)", 4), ("contact_load_outer_N", "Q outer (N)", 4),
                 ("axial_stiffness_N_per_m", "k axial (N/m)", 4),
                 ("radial_stiffness_N_per_m", "k radial (N/m)", 4)]


def _bearing_model_section(inputs: ReportInputs) -> Section:
    section = Section("The bearing model at this session's preload and speeds", "model")
    view = inputs.bearing_model
    if view is None:
        section.blocks.append(Notice(["the bearing model was not available"]))
        return section
    section.blocks.append(view.caption)
    if view.figure is not None:
        section.blocks.append(ReportFigure(view.caption, view.figure))
    if view.records:
        section.blocks.append(Table(
            "Bearing model table (one bearing; SCHEMA section 3)", [c[1] for c in MODEL_COLUMNS],
            [[str(r.get(key, DASH)) if digits == 0 else fmt(r.get(key), digits)
              for key, _, digits in MODEL_COLUMNS] for r in view.records]))
    if view.rig_caption:
        section.blocks.append(view.rig_caption)
        if view.rig_figure is not None:
            section.blocks.append(ReportFigure(view.rig_caption, view.rig_figure))
        section.blocks.append(Table(
            "The rig's bearing state at standstill (one bearing): what each impact run meets",
            [c[1] for c in MODEL_COLUMNS],
            [[str(r.get(key, DASH)) if digits == 0 else fmt(r.get(key), digits)
              for key, _, digits in MODEL_COLUMNS] for r in view.rig_records]))
    if view.warnings:
        section.blocks.append(Notice(view.warnings))
    return section


# ---- the paper beside the session ------------------------------------------------------------

@dataclass(frozen=True)
class PaperRow:
    figure: PaperFigure
    label: str                     # what of this session it is set beside
    session_value: float | None
    session_ci: tuple[float, float] | None
    difference: float | None       # session - paper, in the figure's unit
    agreement: str


def paper_rows(inputs: ReportInputs, paper: dict[str, PaperFigure]) -> list[PaperRow]:
    """Each published figure beside this session's value (several rows when several signals)."""
    rows: list[PaperRow] = []
    result = inputs.result
    trend = result.get("stiffness_trend") or {}
    for figure in paper.values():
        compare = figure.compare
        if compare == "stiffness_slope":
            value = trend.get("slope_N_per_m_per_C")
            ci = trend.get("slope_ci95")
            rows.append(_row(figure, "measured stiffness slope", value, ci))
        elif compare == "stiffness_change":
            value, label = _change_over(trend, figure.conditions.get("delta_T_C", 40.0))
            rows.append(_row(figure, label, value, None))
        elif compare in ("rms_change", "p2p_change"):
            key = "rms_change_percent" if compare == "rms_change" else "peak_to_peak_change_percent"
            matches = [c for c in result.get("vibration_change") or []
                       if c.get("speed_rpm") is not None
                       and abs(c["speed_rpm"] - figure.conditions.get("speed_rpm", -1)) < 0.5]
            if not matches:
                rows.append(_row(figure, f"no vibration change at {figure.speed_rpm:g} rpm", None,
                                 None))
            for c in matches:
                span = f"{fmt(c.get('from_C'), 3)} → {fmt(c.get('to_C'), 3)} °C"
                rows.append(_row(figure, f"{c.get('signal')} ({span})", c.get(key), None))
        elif compare == "model_stiffness":
            # the paper's stiffness equation is the axial K_a; the radial is shown beside it
            rows.append(_row(figure, "this project's bearing model, axial stiffness",
                             inputs.paper_model.get(compare), None))
            rows.append(_row(figure, "this project's bearing model, radial stiffness",
                             inputs.paper_model.get("model_stiffness_radial"), None))
        elif compare.startswith("model_"):
            value = inputs.paper_model.get(compare)
            rows.append(_row(figure, "this project's bearing model, same conditions", value, None))
        else:  # fe_vs_theory: nothing here to compare
            rows.append(PaperRow(figure, "no finite-element model in this project", None, None,
                                 None, "reference only"))
    return rows


def _change_over(trend: dict, delta_T_C: float) -> tuple[float | None, str]:
    slope, intercept = trend.get("slope_N_per_m_per_C"), trend.get("intercept_N_per_m")
    span = trend.get("temperature_range_C")
    if slope is None or intercept is None or not span:
        return None, "measured stiffness change"
    if abs((span[1] - span[0]) - delta_T_C) < 1.0 and trend.get("change_percent") is not None:
        return trend["change_percent"], f"measured change {fmt(span[0], 3)} → {fmt(span[1], 3)} °C"
    k_start = intercept + slope * span[0]
    return (100.0 * slope * delta_T_C / k_start,
            f"fitted line over {delta_T_C:g} K from {fmt(span[0], 3)} °C")


def _row(figure: PaperFigure, label: str, value, ci) -> PaperRow:
    if value is None or not math.isfinite(float(value)):
        return PaperRow(figure, label, None, None, None, "not measured")
    value = float(value)
    ci_tuple = (float(ci[0]), float(ci[1])) if ci and None not in ci else None
    return PaperRow(figure, label, value, ci_tuple, value - figure.value,
                    agreement(figure.value, value, ci_tuple))


def agreement(paper_value: float, value: float, ci: tuple[float, float] | None = None) -> str:
    """A word on how a session's value compares with the paper's.

    Inside this session's 95 % interval -> "agrees (within the 95 % interval)"; otherwise by the
    relative difference: below 10 % "agrees", below 30 % "close", else "differs"; a sign opposite
    to the paper's -> "opposite trend". The thresholds are this project's reading aid, not the
    paper's.
    """
    if ci is not None and ci[0] <= paper_value <= ci[1]:
        return "agrees (within the 95 % interval)"
    if paper_value != 0 and value != 0 and math.copysign(1, value) != math.copysign(1, paper_value):
        return "opposite trend"
    relative = abs(value - paper_value) / abs(paper_value) if paper_value else math.inf
    if relative < 0.10:
        return "agrees (within 10 %)"
    if relative < 0.30:
        return "close (within 30 %)"
    return "differs"


def _paper_section(inputs: ReportInputs, paper: dict[str, PaperFigure]) -> Section:
    section = Section("The paper's published figures beside this session", "paper")
    rows = paper_rows(inputs, paper)
    section.blocks.append(
        "The paper's experiment (section 5) and its bearing model (sections 2.3, 3.2 and 6), each "
        "beside what this session measured or what this project's bearing model gives under the "
        "paper's conditions. Difference = this session - paper, in the figure's unit.")
    section.blocks.append(Table(
        "Paper against this session",
        ["quantity", "paper", "unit", "where in the paper", "this session", "value",
         "95 % interval", "difference", "agreement"],
        [[r.figure.quantity, fmt(r.figure.value, 4), r.figure.unit, r.figure.provenance,
          r.label, fmt(r.session_value, 4), fmt_interval(r.session_ci), fmt(r.difference, 3),
          r.agreement] for r in rows]))
    not_measured = [f"{r.figure.key}: {r.label}" for r in rows if r.agreement == "not measured"]
    if not_measured:
        section.blocks.append(Notice([f"no value in this session for {x}" for x in not_measured]))
    percent = [r for r in rows if r.figure.unit == "%" and r.figure.compare != "fe_vs_theory"]
    if percent:
        section.blocks.append(ReportFigure(
            "The paper's percentages beside this session's (grey: paper; blue: this session)",
            figs.paper_comparison_figure([_short_label(r) for r in percent],
                                         [r.figure.value for r in percent],
                                         [r.session_value for r in percent], "change (%)",
                                         "Paper against this session")))
    return section


def _short_label(row: PaperRow) -> str:
    source = row.label.split(" (")[0] if row.figure.compare in ("rms_change", "p2p_change") else (
        row.label.replace("this project's bearing ", "") if row.figure.compare.startswith("model_")
        else "measured")
    return f"{row.figure.key} · {source}"


def _recommendation_section(inputs: ReportInputs) -> Section:
    section = Section("Temperature for a target", "recommend")
    section.blocks.append(Table(
        "Bearing temperature setpoints for the targets asked",
        ["target", "quantity", "reachable", "setpoint (°C)", "95 % interval (°C)", "basis",
         "message"],
        [[f"{fmt(r.target)} {r.target_unit}", r.what, "yes" if r.reachable else "no",
          fmt(r.temperature_C, 4),
          DASH if r.ci95_C is None else " to ".join(
              "beyond the range" if c is None else fmt(c, 4) for c in r.ci95_C),
          r.basis, r.message] for r in inputs.recommendations]))
    return section


# ---- rendering: HTML -------------------------------------------------------------------------

CSS = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1100px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.45}
h1{font-size:1.6em;border-bottom:2px solid #08519c;padding-bottom:.2em}
h2{font-size:1.3em;margin-top:1.8em;border-bottom:1px solid #ccc}
h3{font-size:1.1em;margin-top:1.4em}
table{border-collapse:collapse;margin:.8em 0 1.2em;font-size:.86em}
caption{caption-side:top;text-align:left;font-weight:600;padding:.3em 0}
th,td{border:1px solid #bbb;padding:.25em .5em;text-align:left;vertical-align:top}
th{background:#eef3f8}
td.num{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
figure{margin:1em 0 1.6em}
figure img{max-width:100%;height:auto;border:1px solid #eee}
figcaption{font-size:.86em;color:#444;margin-top:.3em}
.warn{background:#fff4e5;border-left:4px solid #f0a030;padding:.4em .8em;margin:.6em 0;font-size:.88em}
.warn ul{margin:.2em 0;padding-left:1.2em}
nav ul{columns:2;font-size:.9em}
.meta{color:#555;font-size:.88em}
"""


def render_html(report: Report, *, progress: ProgressCallback | None = None) -> str:
    """The report as one self-contained HTML page."""
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
           f"<title>{html.escape(report.title)}</title>", f"<style>{CSS}</style></head><body>",
           f"<h1>{html.escape(report.title)}</h1>",
           (f'<p class="meta">Written {html.escape(report.generated_utc)} by '
           f"{html.escape(SOFTWARE)}.</p>"), "<nav><ul>"]
    for s in report.sections:
        indent = ' style="margin-left:1em"' if s.level > 2 else ""
        out.append(f'<li{indent}><a href="#{html.escape(s.key)}">{html.escape(s.title)}</a></li>')
    out.append("</ul></nav>")
    n_figures = max(len(report.figures), 1)
    done = 0
    for s in report.sections:
        out.append(f'<section id="{html.escape(s.key)}"><h{s.level}>{html.escape(s.title)}'
                   f"</h{s.level}>")
        for block in s.blocks:
            if isinstance(block, str):
                out.append(f"<p>{html.escape(block)}</p>")
            elif isinstance(block, Table):
                out.append(_html_table(block))
            elif isinstance(block, Notice):
                items = "".join(f"<li>{html.escape(line)}</li>" for line in block.lines)
                out.append(f'<div class="warn"><strong>Warning</strong><ul>{items}</ul></div>')
            elif isinstance(block, ReportFigure):
                data = base64.b64encode(block.png).decode("ascii")
                out.append(f'<figure><img alt="{html.escape(block.caption)}" '
                           f'src="data:image/png;base64,{data}"><figcaption>'
                           f"{html.escape(block.caption)}</figcaption></figure>")
                done += 1
                if progress:
                    progress(done / n_figures, "rendering figures")
        out.append("</section>")
    out.append("</body></html>")
    return "\n".join(out)


NUMERIC = ' class="num"'


def _html_table(table: Table) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in table.columns)
    body = []
    for row in table.rows:
        cells = "".join(f"<td{NUMERIC if _numeric(c) else ''}>{html.escape(c)}</td>" for c in row)
        body.append(f"<tr>{cells}</tr>")
    return (f"<table><caption>{html.escape(table.caption)}</caption><thead><tr>{head}</tr></thead>"
            f"<tbody>{''.join(body)}</tbody></table>")


def _numeric(text: str) -> bool:
    try:
        float(text.split(" ")[0].replace("%", ""))
    except ValueError:
        return False
    return True


def write_html(report: Report, path: str | Path, *,
               progress: ProgressCallback | None = None) -> Path:
    path = Path(path)
    try:
        path.write_text(render_html(report, progress=progress), encoding="utf-8")
    except OSError as exc:
        raise BadFileError(f"{path}: cannot write the report ({exc.strerror})") from None
    return path


# ---- rendering: PDF --------------------------------------------------------------------------

PAGE_IN = (11.69, 8.27)     # A4 landscape: the widest tables fit
LINES_PER_PAGE = 70


def write_pdf(report: Report, path: str | Path, *,
              progress: ProgressCallback | None = None) -> Path:
    """The same content as the HTML: text and tables as monospaced pages, each figure a page."""
    from matplotlib.backends.backend_pdf import PdfPages
    from matplotlib.figure import Figure

    path = Path(path)
    lines: list[str] = [report.title, f"Written {report.generated_utc} by {SOFTWARE}", ""]
    pending: list[object] = []          # text line groups and figures, in order

    def flush_text() -> None:
        if lines:
            pending.append(list(lines))
            lines.clear()

    for s in report.sections:
        lines.extend(["", s.title.upper() if s.level == 2 else s.title, ""])
        for block in s.blocks:
            if isinstance(block, str):
                lines.extend(_wrap(block))
            elif isinstance(block, Table):
                lines.extend(_text_table(block))
            elif isinstance(block, Notice):
                for line in block.lines:
                    lines.extend(_wrap("WARNING: " + line))
            elif isinstance(block, ReportFigure):
                flush_text()
                pending.append(block)
    flush_text()
    try:
        with PdfPages(path) as pdf:
            n = max(len(pending), 1)
            for i, item in enumerate(pending):
                if isinstance(item, ReportFigure):
                    page = item.figure
                    if page._suptitle is None:
                        page.suptitle(item.caption[:110], fontsize=8)
                    pdf.savefig(page)
                else:
                    for start in range(0, len(item), LINES_PER_PAGE):
                        page = Figure(figsize=PAGE_IN)
                        page.text(0.04, 0.97, "\n".join(item[start:start + LINES_PER_PAGE]),
                                  family="monospace", fontsize=6.0, va="top")
                        pdf.savefig(page)
                if progress:
                    progress((i + 1) / n, "writing the PDF")
            info = pdf.infodict()
            info["Title"] = report.title
            info["Creator"] = SOFTWARE
    except OSError as exc:
        raise BadFileError(f"{path}: cannot write the PDF ({exc.strerror})") from None
    return path


def _wrap(text: str, width: int = 200) -> list[str]:
    import textwrap

    return textwrap.wrap(text, width) or [""]


def _text_table(table: Table, max_cell: int = 28) -> list[str]:
    """A table as monospaced lines; long cells wrap onto further lines of their row."""
    import textwrap

    wrapped = [[textwrap.wrap(c, max_cell) or [""] for c in row]
               for row in [table.columns] + table.rows]
    widths = [max(len(part) for row in wrapped for part in row[i])
              for i in range(len(table.columns))]
    lines = [table.caption]
    for j, row in enumerate(wrapped):
        for k in range(max(len(cell) for cell in row)):
            lines.append("  ".join((cell[k] if k < len(cell) else "").ljust(w)
                                   for cell, w in zip(row, widths)).rstrip())
        if j == 0:
            lines.append("  ".join("-" * w for w in widths))
    return lines + [""]


# ---- gathering the inputs ------------------------------------------------------------------

def load_result(path: str | Path) -> dict:
    """A result JSON of SCHEMA.md section 2 (BadFileError when it is not one)."""
    import json

    path = Path(path)
    try:
        result = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise BadFileError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BadFileError(f"{path}: not a readable JSON file ({exc})") from None
    if not isinstance(result, dict) or result.get("format") != "rig-analysis":
        raise BadFileError(f"{path}: not an analysis result (format is not 'rig-analysis')")
    if not isinstance(result.get("format_version"), int) or result["format_version"] > 1:
        raise BadFileError(f"{path}: analysis result format_version "
                           f"{result.get('format_version')!r} is not supported (1 is)")
    if not isinstance(result.get("runs"), list):
        raise BadFileError(f"{path}: the result has no 'runs' list")
    return result


def session_info(path: str | Path) -> SessionInfo:
    """The session file's attributes through daq.store."""
    from daq.store import open_session

    with open_session(path) as session:
        attrs = session.attrs
        warnings = list(session.warnings)
        ends = [r.t_end_s for r in session.runs if r.t_end_s is not None and math.isfinite(r.t_end_s)]

    def text(key: str) -> str | None:
        value = attrs.get(key)
        return None if value is None or value == "" else str(value)

    rig = attrs.get("rig") if isinstance(attrs.get("rig"), dict) else {}
    plan = attrs.get("plan") if isinstance(attrs.get("plan"), dict) else {}
    return SessionInfo(str(path), text("bearing"), text("created_utc"), text("software"),
                       text("session_uuid"), text("exit_status"), text("reason"), rig, plan,
                       warnings, max(ends) if ends else None)


def details_from_session_result(session_result) -> tuple[dict[str, ImpactDetail], list[Spectrum]]:
    """The arrays of an ``analysis.session.SessionResult`` the report draws (hits, FRFs, spectra)."""
    impact: dict[str, ImpactDetail] = {}
    spectra: list[Spectrum] = []
    for run in session_result.runs:
        if run.impact is not None and run.impact.blocks is not None:
            hits = run.impact.blocks.hits
            stiffness = run.impact.stiffness
            frf = stiffness.frf if stiffness is not None else None
            estimate = frf.estimate(stiffness.estimator) if frf is not None else None
            impact[run.run_id] = ImpactDetail(
                run.run_id, np.array([h.t_s for h in hits]),
                np.array([h.peak_force_N for h in hits]),
                ["accepted" if h.accepted else (h.reason or "other") for h in hits],
                frf.frequencies_Hz if frf is not None else None, estimate,
                frf.coherence if frf is not None else None)
        for name, signal in (run.vibration or {}).items():
            m = signal.metrics
            if m is None or m.psd is None or not len(m.psd):
                continue
            spectra.append(Spectrum(run.run_id, name, f"{signal.unit}/√Hz", run.speed_rpm,
                                    run.temperature_C, np.asarray(m.frequencies_Hz),
                                    np.sqrt(np.maximum(np.asarray(m.psd), 0.0)),
                                    dict(run.defect_frequencies_Hz or {})))
    return impact, spectra


def paper_model_values(bearing: str, paper: dict[str, PaperFigure]) -> tuple[dict, list[str]]:
    """This project's bearing model under the conditions of each of the paper's simulated figures.

    Changes from dT = 0 to ``delta_T_C``: contact angles in degrees, contact loads and stiffness in
    percent. The paper's "bearing stiffness" is compared with the axial stiffness (its eq. for
    K_a); the radial change is returned as ``model_stiffness_radial``.
    """
    from rigsim.bearing import preset, solve

    values: dict[str, float | None] = {}
    warnings: list[str] = []
    conditions = {f.compare: f.conditions for f in paper.values() if f.compare.startswith("model_")}
    if not conditions:
        return values, warnings
    first = next(iter(conditions.values()))
    speed, preload = first.get("speed_rpm", 0.0), first.get("preload_N", 300.0)
    delta = first.get("delta_T_C", 40.0)
    state = solve(preset(bearing), speed_rpm=speed, delta_T_C=np.array([0.0, delta]),
                  preload_N=preload, mode="spring")
    if not np.all(state.converged):
        warnings.append(f"bearing model did not converge at {speed:g} rpm, {preload:g} N: no "
                        "model values beside the paper's simulation")
        return values, warnings

    def change(name: str, relative: bool) -> float:
        a, b = (float(x) for x in np.asarray(getattr(state, name)))
        return 100.0 * (b / a - 1.0) if relative else b - a

    values["model_contact_angle_inner"] = change("contact_angle_inner_deg", False)
    values["model_contact_angle_outer"] = change("contact_angle_outer_deg", False)
    values["model_contact_load_inner"] = change("contact_load_inner_N", True)
    values["model_contact_load_outer"] = change("contact_load_outer_N", True)
    values["model_stiffness"] = change("axial_stiffness_N_per_m", True)
    values["model_stiffness_radial"] = change("radial_stiffness_N_per_m", True)
    return values, warnings


def bearing_model_view(bearing: str, preload_N: float, speeds_rpm: Sequence[float],
                       preload_mode: str = "spring", delta_T_max_C: float = 40.0) -> BearingModelView:
    """The bearing model at the session's preload and speeds over 0..delta_T_max (Fig. 5 panels)."""
    from rigsim.bearing import preset, solve

    speeds = sorted({float(s) for s in speeds_rpm}) or [0.0]
    delta = np.linspace(0.0, delta_T_max_C, 9)
    grid_speed, grid_delta = np.meshgrid(speeds, delta, indexing="ij")
    state = solve(preset(bearing), speed_rpm=grid_speed.ravel(), delta_T_C=grid_delta.ravel(),
                  preload_N=preload_N, mode=preload_mode)
    records = state.to_records()
    warnings = []
    if not np.all(state.converged):
        warnings.append(f"bearing model: {int(np.sum(~np.asarray(state.converged)))} operating "
                        "points did not converge (shown as —)")
    caption = (f"{bearing}, {preload_mode} preload {preload_N:g} N, speeds "
               f"{', '.join(f'{s:g}' for s in speeds)} rpm, temperature rise 0 to "
               f"{delta_T_max_C:g} K (the paper's Fig. 5 panels: contact angles, contact loads, "
               "stiffness)")
    figure = figs.bearing_model_figure(records, speeds)
    shown = [r for r in records if r["delta_T_C"] in (0.0, delta_T_max_C / 2, delta_T_max_C)]
    return BearingModelView(caption, figure, shown, warnings)


def _add_rig_state(view: BearingModelView, model, result: dict) -> None:
    """The bearing state of the rig's own preload arrangement (mode, interference) at standstill
    over the session's temperatures: the state behind each impact run's stiffness."""
    from analysis.fit import bearing_states

    temps = [r["temperature_C"] for r in result.get("runs", [])
             if r.get("temperature_C") is not None]
    top = max(temps) if temps else model.reference_temperature_C + 40.0
    grid = np.linspace(model.reference_temperature_C, max(top, model.reference_temperature_C + 1),
                       9)
    state = bearing_states(model, grid)
    records = state.to_records()
    if not np.all(state.converged):
        view.warnings.append("rig bearing state: some temperatures did not converge (shown as —)")
    view.rig_caption = (
        f"The rig's own arrangement ({model.preload_mode} preload, {model.preload_N:g} N at "
        f"{model.reference_temperature_C:g} °C, interference {model.interference_rate_m_per_K:.3g}"
        " m/K as described) at standstill, from the reference temperature to the warmest run; "
        "ΔT counts from the reference")
    view.rig_figure = figs.bearing_model_figure(records, [0.0])
    view.rig_records = records[::2]


def gather(source: str | Path, *, rig: str | Path | None = None, session_result=None,
           progress: ProgressCallback | None = None) -> ReportInputs:
    """Everything the report needs from a session file or a result JSON (and a rig file).

    A session is analysed with ``analysis.session.analyze_session``; a result JSON is read, and
    when the session it names is found beside it, that session is analysed again for the arrays
    the JSON does not carry (hit times, FRFs, spectra). ``session_result``: the session's
    analysis when the caller has it already (it is not repeated). The rig description comes from
    ``rig``, else from the session; the fit needs it.
    """
    from analysis.fit import StiffnessData, fit_stiffness_trend, rig_model
    from analysis.session import AnalysisSettings, analyze_session

    source = Path(source)
    report = progress or (lambda fraction, message: None)
    warnings: list[str] = []
    session_path: Path | None = None
    settings = AnalysisSettings()
    if source.suffix.lower() == ".json":
        result = load_result(source)
        named = Path(str(result.get("session", "")))
        candidate = named if named.is_absolute() else source.parent / named
        if named.name and candidate.is_file():
            session_path = candidate
            band = result.get("runs") and next((r.get("band_Hz") for r in result["runs"]
                                                 if r.get("band_Hz")), None)
            estimator = next((r.get("estimator") for r in result["runs"] if r.get("estimator")),
                             "H1")
            settings = AnalysisSettings(band_Hz=tuple(band) if band else settings.band_Hz,
                                        estimator=estimator)
        else:
            warnings.append(f"the session {named.name or '(not named)'} is not beside "
                            f"{source.name}: hit times, FRFs and spectra are not shown")
    else:
        session_path = source
        result = None
    if session_path is not None and session_result is None:
        report(0.0, f"analysing {session_path.name}")
        session_result = analyze_session(
            session_path, settings, callback=lambda f, m: report(0.6 * f, m))
    if result is None:
        result = session_result.to_dict()
    report(0.6, "reading the session")
    info = session_info(session_path) if session_path is not None else None
    impact, spectra = (details_from_session_result(session_result) if session_result is not None
                       else ({}, []))
    bearing = (info.bearing if info and info.bearing else result.get("bearing")) or None
    model, rig_rows = None, []
    description = rig if rig is not None else (info.rig if info and info.rig else None)
    if description is not None:
        try:
            model = rig_model(description)
            rig_rows = _rig_rows(model)
            bearing = bearing or getattr(model.geometry, "name", None)
        except RigError as exc:
            warnings.append(f"rig description not usable for the model fit: {exc}")
    else:
        warnings.append("no rig description (neither --rig nor a session with one): no model fit")
    comparison = None
    data = StiffnessData.from_result(result)
    if model is not None:
        if data.n >= 2:
            report(0.65, "fitting the model")
            comparison = fit_stiffness_trend(model, data,
                                             progress=lambda f, m: report(0.65 + 0.25 * f, m))
        else:
            warnings.append(f"{data.n} impact run(s) with a stiffness: no model fit (needs 2)")
    report(0.9, "bearing model")
    paper = paper_figures()
    paper_model, view = {}, None
    if bearing:
        try:
            paper_model, more = paper_model_values(bearing, paper)
            warnings += more
            speeds = [r.get("speed_rpm") or 0.0 for r in result["runs"]
                      if r.get("kind") == "vibration"]
            preload = model.preload_N if model is not None else 300.0
            view = bearing_model_view(bearing, preload, speeds or [0.0])
            if model is not None:
                _add_rig_state(view, model, result)
        except RigError as exc:
            warnings.append(f"bearing model not available for {bearing!r}: {exc}")
    else:
        warnings.append("the bearing is not known: no bearing model")
    report(1.0, "inputs gathered")
    return ReportInputs(result, info, comparison, impact, spectra, view, paper_model, paper,
                        [], warnings, rig_rows)


def _rig_rows(model) -> list[tuple[str, str]]:
    return [
        ("rig", model.name),
        ("bearing positions (m from the rear end)", ", ".join(f"{z:g}" for z in model.bearing_z_m)),
        ("hammer position (m)", f"{model.hammer_z_m:g}"),
        ("shaft length (m), mass (kg)", f"{model.shaft.length_m:g}, {model.shaft.mass_kg:.3g}"),
        ("preload", (f"{model.preload_mode}, {model.preload_N:g} N at "
                    f"{model.reference_temperature_C:g} °C")),
        ("thermal interference (m/K, described)", fmt(model.interference_rate_m_per_K)),
        ("housing stiffness (N/m, described)", fmt(model.housing_stiffness_N_per_m)),
    ]


# ---- temperature for a target (rig recommend) -------------------------------------------------

def rig_description_near(result_path: Path, result: dict) -> dict | None:
    """The rig description stored in the session a result JSON names, when that file is beside it."""
    named = Path(str(result.get("session", "")))
    candidate = named if named.is_absolute() else Path(result_path).parent / named
    if not named.name or not candidate.is_file():
        return None
    info = session_info(candidate)
    return info.rig or None


def recommend(source: str | Path, *, target_stiffness_N_per_m: float | None = None,
              target_vibration_percent: float | None = None, rig: str | Path | None = None,
              speed_rpm: float | None = None, signal: str | None = None, metric: str = "rms",
              max_temperature_C: float = 80.0,
              progress: ProgressCallback | None = None) -> tuple[list[Recommendation], list[str]]:
    """The bearing temperature setpoints for the targets, from a result JSON (and the rig).

    The stiffness target uses the preferred physical explanation fitted to the impact runs
    (the rig description comes from ``rig`` or from the session beside the result); the vibration
    target uses the measured vibration trend. Returns the answers and the fit's warnings.
    """
    from analysis.fit import (
        StiffnessData,
        fit_stiffness_trend,
        rig_model,
        temperature_for_stiffness,
        temperature_for_vibration_change,
    )
    from rigsim.errors import ConfigError

    if target_stiffness_N_per_m is None and target_vibration_percent is None:
        raise ConfigError("give --target-stiffness N_PER_M and/or --target-vibration-change PERCENT")
    source = Path(source)
    result = load_result(source)
    answers: list[Recommendation] = []
    warnings: list[str] = []
    if target_stiffness_N_per_m is not None:
        description = rig if rig is not None else rig_description_near(source, result)
        if description is None:
            raise ConfigError(f"{source.name}: the session it names is not beside it, so the rig "
                              "is not known: give --rig RIG.toml")
        model = rig_model(description)
        data = StiffnessData.from_result(result)
        if data.n < 2:
            raise AnalysisError(f"{source.name}: {data.n} impact run(s) with a stiffness; the fit "
                                "needs at least 2")
        comparison = fit_stiffness_trend(model, data, progress=progress)
        chosen = comparison.fit(comparison.preferred or "linear")
        warnings += list(data.warnings) + chosen.warnings
        low = min(model.reference_temperature_C, float(data.temperature_C.min()))
        answers.append(temperature_for_stiffness(chosen, target_stiffness_N_per_m,
                                                 range_C=(low, max_temperature_C)))
        warnings.append(f"verdict of the fit: {comparison.verdict}")
    if target_vibration_percent is not None:
        answers += temperature_for_vibration_change(result, target_vibration_percent,
                                                    speed_rpm=speed_rpm, signal=signal,
                                                    metric=metric)
    return answers, warnings


def add_recommendations(inputs: ReportInputs, *, target_stiffness_N_per_m: float | None = None,
                        target_vibration_percent: float | None = None,
                        max_temperature_C: float = 80.0) -> None:
    """Add the setpoints for these targets to the report's inputs (its last section shows them)."""
    from analysis.fit import temperature_for_stiffness, temperature_for_vibration_change

    if target_stiffness_N_per_m is not None:
        if inputs.comparison is None:
            inputs.warnings.append("no model fit: no setpoint for the stiffness target")
        else:
            chosen = inputs.comparison.fit(inputs.comparison.preferred or "linear")
            low = float(np.min(inputs.comparison.data.temperature_C))
            inputs.recommendations.append(temperature_for_stiffness(
                chosen, target_stiffness_N_per_m, range_C=(low, max_temperature_C)))
    if target_vibration_percent is not None:
        inputs.recommendations += temperature_for_vibration_change(inputs.result,
                                                                   target_vibration_percent)
