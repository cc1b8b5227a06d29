"""The report's figures: matplotlib ``Figure`` objects built without pyplot (no global state, no
display; the Agg canvas renders them), each with labelled axes and units.

Every function takes arrays in SI units and draws them in the units a reader of the rig expects
(N/m as 10^6 N/m, um, degC, rpm, Hz). :func:`png_bytes` renders a figure for embedding.
"""
from __future__ import annotations

import io
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

DPI = 110
WIDTH_IN = 7.2
VERDICT_COLOURS = {"accepted": "#1b7837", "double_hit": "#c51b7d", "overload": "#d73027",
                   "force_bandwidth": "#fc8d59", "not_decayed": "#4575b4", "other": "#777777"}
MODEL_COLOURS = {"interference": "#d95f02", "ball-growth": "#7570b3", "linear": "#1b9e77"}
DEFECT_STYLES = {"shaft_Hz": ("1x shaft", "#444444"), "cage_Hz": ("cage", "#1b9e77"),
                 "bpfo_Hz": ("BPFO", "#d95f02"), "bpfi_Hz": ("BPFI", "#7570b3"),
                 "bsf_Hz": ("BSF", "#e7298a")}


def png_bytes(figure: Figure) -> bytes:
    """The figure as PNG (Agg), tight around its artists."""
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=DPI, bbox_inches="tight")
    return buffer.getvalue()


def _figure(height_in: float, rows: int = 1, cols: int = 1, **kwargs):
    figure = Figure(figsize=(WIDTH_IN, height_in), layout="constrained")
    axes = figure.subplots(rows, cols, squeeze=False, **kwargs)
    return figure, axes


# ---- impact runs ----------------------------------------------------------------------------

def hits_figure(t_s: np.ndarray | None, force_N: np.ndarray | None, hit_t_s: Sequence[float],
                hit_peak_N: Sequence[float], verdicts: Sequence[str], title: str) -> Figure:
    """Each hit's peak force at its time, marked by its verdict ("accepted" or a reason), over the
    force trace when one is given (else a stem per hit)."""
    figure, axes = _figure(2.8)
    ax = axes[0, 0]
    if t_s is not None and force_N is not None:
        ax.plot(t_s, force_N, color="#999999", lw=0.6, label="force")
    else:
        ax.vlines(hit_t_s, 0.0, hit_peak_N, color="#999999", lw=0.8)
        force_N = np.zeros(1)
    for verdict in dict.fromkeys(verdicts):
        chosen = [i for i, v in enumerate(verdicts) if v == verdict]
        ax.plot(np.asarray(hit_t_s)[chosen], np.asarray(hit_peak_N)[chosen], "o", ms=6, ls="none",
                color=VERDICT_COLOURS.get(verdict, "#777777"),
                label=f"{verdict.replace('_', ' ')} ({len(chosen)})")
    for i, (t, peak) in enumerate(zip(hit_t_s, hit_peak_N)):
        ax.annotate(str(i), (t, peak), textcoords="offset points", xytext=(0, 5), ha="center",
                    fontsize=7)
    ax.set_xlabel("session time (s)")
    ax.set_ylabel("hammer force (N)")
    ax.set_title(title, fontsize=10)
    ax.set_ylim(top=1.2 * max(np.max(hit_peak_N, initial=0.0), np.max(force_N, initial=0.0)))
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.22), ncol=6, frameon=False)
    ax.grid(alpha=0.3)
    return figure


def frf_figure(frequencies_Hz: np.ndarray, receptance_m_per_N: np.ndarray, coherence: np.ndarray,
               band_Hz: Sequence[float] | None, title: str,
               static_stiffness_N_per_m: float | None = None) -> Figure:
    """Averaged receptance: magnitude (log), phase and coherence over frequency."""
    figure, axes = _figure(5.4, 3, 1, sharex=True, height_ratios=[2.2, 1.2, 1.0])
    f = np.asarray(frequencies_Hz)
    h = np.asarray(receptance_m_per_N)
    # up to 1.5 times the analysis band: beyond it the hammer puts in little force
    top = 1.5 * band_Hz[1] if band_Hz is not None else float(np.max(f))
    keep = (f > 0) & (f <= top)
    mag, phase, coh = axes[0, 0], axes[1, 0], axes[2, 0]
    mag.semilogy(f[keep], np.abs(h[keep]) * 1e6, color="#08519c", lw=1.0, label="|H| receptance")
    if static_stiffness_N_per_m:
        mag.axhline(1e6 / static_stiffness_N_per_m, color="#d95f02", ls="--", lw=1.0,
                    label=f"1/k static = {1e6 / static_stiffness_N_per_m:.3g} µm/N")
    mag.set_ylabel("|H| (µm/N)")
    mag.set_title(title, fontsize=10)
    mag.legend(fontsize=8)
    phase.plot(f[keep], np.degrees(np.angle(h[keep])), color="#08519c", lw=1.0)
    phase.set_ylabel("phase (deg)")
    phase.set_yticks([-180, -90, 0, 90, 180])
    coh.plot(f[keep], np.asarray(coherence)[keep], color="#238b45", lw=1.0)
    coh.set_ylabel("coherence")
    coh.set_ylim(0, 1.05)
    coh.set_xlabel("frequency (Hz)")
    for ax in (mag, phase, coh):
        ax.grid(alpha=0.3)
        if band_Hz is not None:
            ax.axvspan(band_Hz[0], band_Hz[1], color="#fee391", alpha=0.25, lw=0)
    return figure


# ---- stiffness against temperature --------------------------------------------------------

def stiffness_trend_figure(temperature_C: np.ndarray, stiffness_N_per_m: np.ndarray,
                           ci95_N_per_m: np.ndarray, curves: Mapping[str, tuple],
                           band: tuple | None, paper_line: tuple | None, title: str) -> Figure:
    """Measured stiffness (95 % bars) with the fitted curves and their 95 % bands.

    ``curves``: name -> (temperature_C, stiffness_N_per_m, label); ``band``: (temperature_C,
    lower, upper, label) or a list of them; ``paper_line``: (temperature_C, stiffness_N_per_m,
    label).
    """
    figure, axes = _figure(3.8)
    ax = axes[0, 0]
    scale = 1e-6
    bands = [] if band is None else (band if isinstance(band, list) else [band])
    for t, lower, upper, label in bands:
        colour = "#c7e9c0" if label.startswith("linear") else "#fdae6b"
        ax.fill_between(t, lower * scale, upper * scale, color=colour, alpha=0.6, lw=0,
                        label=label)
    for name, (t, k, label) in curves.items():
        ax.plot(t, k * scale, color=MODEL_COLOURS.get(name, "#555555"), lw=1.6, label=label,
                ls="-" if name != "linear" else "--")
    if paper_line is not None:
        t, k, label = paper_line
        ax.plot(t, k * scale, color="#000000", lw=1.0, ls=":", label=label)
    ci = np.asarray(ci95_N_per_m, dtype=float)
    k = np.asarray(stiffness_N_per_m, dtype=float)
    yerr = np.vstack([k - ci[:, 0], ci[:, 1] - k]) * scale if ci.size else None
    if yerr is not None:
        yerr = np.where(np.isfinite(yerr), yerr, 0.0)
    ax.errorbar(temperature_C, k * scale, yerr=yerr, fmt="o", color="#08306b", ms=5,
                capsize=3, label="measured (95 % interval)", zorder=5)
    ax.set_xlabel("bearing temperature (°C)")
    ax.set_ylabel("static stiffness at the nose (10$^6$ N/m)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    return figure


def residuals_figure(temperature_C: np.ndarray, residuals: Mapping[str, np.ndarray]) -> Figure:
    """Normalised residuals (measured - model) / sigma of each explanation."""
    figure, axes = _figure(2.8)
    ax = axes[0, 0]
    offsets = np.linspace(-0.4, 0.4, max(len(residuals), 1))
    for offset, (name, r) in zip(offsets, residuals.items()):
        ax.plot(np.asarray(temperature_C) + offset, r, "o", ms=5,
                color=MODEL_COLOURS.get(name, "#555555"), label=name)
    ax.axhline(0.0, color="#000000", lw=0.8)
    for level in (-2, 2):
        ax.axhline(level, color="#999999", lw=0.8, ls="--")
    ax.set_xlabel("bearing temperature (°C)")
    ax.set_ylabel("(measured - model) / σ")
    ax.set_title("Residuals of each explanation (dashed: ±2 σ)", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return figure


# ---- vibration ------------------------------------------------------------------------------

def vibration_trend_figure(signals: Mapping[str, tuple[str, Mapping[float, tuple]]]) -> Figure:
    """RMS and peak-to-peak against temperature: a row per signal, one line per speed.

    ``signals``: name -> (unit, {speed_rpm: (temperature_C, rms, peak_to_peak)}), SI units.
    """
    figure, axes = _figure(1.0 + 2.3 * len(signals), len(signals), 2)
    for row, (signal, (unit, curves)) in enumerate(signals.items()):
        factor, shown = _display_unit(unit)
        for speed, (t, rms, p2p) in sorted(curves.items()):
            for ax, values in ((axes[row, 0], rms), (axes[row, 1], p2p)):
                ax.plot(t, np.asarray(values, dtype=float) * factor, "o-", ms=4,
                        label=f"{speed:g} rpm")
        for ax, name in ((axes[row, 0], "RMS"), (axes[row, 1], "peak-to-peak")):
            ax.set_ylabel(f"{name} ({shown})")
            ax.set_title(f"{signal}: {name}", fontsize=9)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("bearing temperature (°C)")
    return figure


def spectrum_figure(panels: Sequence[tuple[str, str, Sequence[tuple[str, np.ndarray, np.ndarray]]]],
                    defect_lines_Hz: Mapping[str, float], title: str,
                    f_max_Hz: float | None = None) -> Figure:
    """Amplitude spectra with the bearing's defect lines: a panel per signal.

    ``panels``: (signal, unit, [(label, frequencies_Hz, amplitude), ...]).
    """
    figure, axes = _figure(0.8 + 2.2 * len(panels), len(panels), 1, sharex=True)
    for row, (signal, unit, curves) in enumerate(panels):
        ax = axes[row, 0]
        factor, shown = _display_unit(unit)
        top = f_max_Hz or max(float(np.max(f)) for _, f, _ in curves)
        for label, f, a in curves:
            f = np.asarray(f)
            keep = (f > 0) & (f <= top)
            ax.semilogy(f[keep], np.maximum(np.asarray(a)[keep] * factor, 1e-30), lw=0.7,
                        label=label)
        for key, value in defect_lines_Hz.items():
            name, colour = DEFECT_STYLES.get(key, (key, "#777777"))
            if value is not None and np.isfinite(value) and value <= top:
                ax.axvline(value, color=colour, lw=1.0, ls="--",
                           label=f"{name} {value:.1f} Hz" if row == 0 else None)
        ax.set_ylabel(f"{signal}\n({shown})", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, ncol=4, loc="upper right")
    axes[0, 0].set_title(title, fontsize=10)
    axes[-1, 0].set_xlabel("frequency (Hz)")
    return figure


def _display_unit(unit: str) -> tuple[float, str]:
    """(factor, unit shown) for an SI unit, also per root hertz: m -> µm, m/s -> mm/s."""
    base, _, per = unit.partition("/√")
    factor, shown = {"m": (1e6, "µm"), "m/s": (1e3, "mm/s")}.get(base, (1.0, base))
    return factor, f"{shown}/√{per}" if per else shown


# ---- the paper beside the session ----------------------------------------------------------

def paper_comparison_figure(labels: Sequence[str], paper: Sequence[float],
                            session: Sequence[float | None], unit: str, title: str) -> Figure:
    """Paired bars: the paper's figure and this session's, for quantities of one unit."""
    figure, axes = _figure(0.9 + 0.42 * len(labels))
    ax = axes[0, 0]
    y = np.arange(len(labels))
    ax.barh(y + 0.2, paper, height=0.38, color="#bdbdbd", label="paper")
    shown = [np.nan if v is None else v for v in session]
    ax.barh(y - 0.2, shown, height=0.38, color="#2171b5", label="this session")
    for yi, v in zip(y, session):
        if v is None:
            ax.text(0, yi - 0.2, " — (not measured)", va="center", fontsize=7)
    ax.set_yticks(y, labels, fontsize=8)
    ax.invert_yaxis()
    ax.axvline(0, color="#000000", lw=0.8)
    ax.set_xlabel(unit)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="x")
    return figure


# ---- the bearing model (the paper's Fig. 5 panels) ---------------------------------------------

def bearing_model_figure(records: Sequence[Mapping], speeds_rpm: Sequence[float]) -> Figure:
    """Contact angles, contact loads and stiffness of one bearing against temperature rise, one
    line per speed (records: SCHEMA.md section 3 rows)."""
    panels = [("contact_angle_inner_deg", "(a) inner contact angle (deg)", 1.0),
              ("contact_angle_outer_deg", "(b) outer contact angle (deg)", 1.0),
              ("contact_load_inner_N", "(c) inner contact load (N)", 1.0),
              ("contact_load_outer_N", "(d) outer contact load (N)", 1.0),
              ("axial_stiffness_N_per_m", "(e) axial stiffness (N/µm)", 1e-6),
              ("radial_stiffness_N_per_m", "(f) radial stiffness (N/µm)", 1e-6)]
    figure, axes = _figure(6.4, 3, 2, sharex=True)
    for ax, (key, label, factor) in zip(axes.ravel(), panels):
        for speed in speeds_rpm:
            rows = sorted((r for r in records if abs(r["speed_rpm"] - speed) < 0.5),
                          key=lambda r: r["delta_T_C"])
            x = [r["delta_T_C"] for r in rows]
            y = [np.nan if r.get(key) is None else r[key] * factor for r in rows]
            ax.plot(x, y, "o-", ms=3, label=f"{speed:g} rpm")
        ax.set_title(label, fontsize=9)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("temperature rise ΔT (K)")
    axes[0, 0].legend(fontsize=7)
    return figure
