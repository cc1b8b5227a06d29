"""A realistic analysis result (SCHEMA.md section 2) and the arrays a report draws, for the tests.

The SCHEMA example extended to a campaign: nine impact runs from 20 to 60 C on the paper's line
(6.67e6 N/m at 20 C, +2.0e4 N/m per C) with scatter inside their intervals, one impact run whose
hits were all rejected (nulls and warnings), and vibration runs at 5000 and 10 000 rpm whose RMS
falls and saturates as the bearing closes.
"""
from __future__ import annotations

from html.parser import HTMLParser

import numpy as np

from analysis.report import ImpactDetail, Spectrum

TEMPERATURES_C = np.arange(20.0, 61.0, 5.0)
K20_N_PER_M = 6.67e6
SLOPE_N_PER_M_PER_C = 2.0e4


def campaign_result(seed: int = 7) -> dict:
    rng = np.random.default_rng(seed)
    runs = []
    number = 1
    for t in TEMPERATURES_C:
        temperature = float(t + rng.normal(0, 0.03))
        k = K20_N_PER_M + SLOPE_N_PER_M_PER_C * (temperature - 20.0)
        sigma = 0.0035 * k
        k_measured = float(k + rng.normal(0, sigma))
        runs.append({
            "run_id": f"run-{number:04d}", "kind": "impact", "temperature_C": temperature,
            "speed_rpm": 0.0, "hits_detected": 10, "hits_used": 8,
            "rejected": [{"hit": 3, "reason": "double_hit"}, {"hit": 7, "reason": "overload"}],
            "estimator": "H1", "coherence_min": 0.97, "band_Hz": [5.0, 2000.0],
            "static_stiffness_N_per_m": k_measured,
            "static_stiffness_ci95_N_per_m": [k_measured - 1.96 * sigma, k_measured + 1.96 * sigma],
            "natural_frequency_Hz": 834.0 * np.sqrt(k / K20_N_PER_M) ** 0.5,
            "damping_ratio": 0.021, "modal_stiffness_N_per_m": 1.3 * k_measured,
            "min_dynamic_stiffness_N_per_m": 0.042 * k_measured})
        number += 1
        for speed, scale in ((5000.0, 1.0), (10000.0, 1.8)):
            fall = 0.35 + 0.65 * np.exp(-(temperature - 20.0) / 7.0)
            runs.append({
                "run_id": f"run-{number:04d}", "kind": "vibration", "temperature_C": temperature,
                "speed_rpm": speed,
                "signals": {
                    "disp_nose_x": {"role": "displacement", "unit": "m",
                                    "rms": 1.2e-6 * scale * fall,
                                    "peak_to_peak": 4.1e-6 * scale * fall},
                    "acc_front": {"role": "acceleration", "unit": "m/s^2",
                                  "rms": 0.83 * scale * fall, "peak_to_peak": 5.2 * scale * fall,
                                  "velocity_rms_10_1000Hz_m_per_s": 0.00041 * scale * fall}}})
            number += 1
    runs.append({
        "run_id": f"run-{number:04d}", "kind": "impact", "temperature_C": 60.1, "speed_rpm": 0.0,
        "hits_detected": 3, "hits_used": 0,
        "rejected": [{"hit": 0, "reason": "double_hit"}, {"hit": 1, "reason": "overload"},
                     {"hit": 2, "reason": "other", "detail": "trigger at the end of the record"}],
        "estimator": "H1", "coherence_min": None, "band_Hz": [5.0, 2000.0],
        "static_stiffness_N_per_m": None, "static_stiffness_ci95_N_per_m": None,
        "natural_frequency_Hz": None, "damping_ratio": None, "modal_stiffness_N_per_m": None,
        "min_dynamic_stiffness_N_per_m": None,
        "warnings": ["no accepted hit: every hit was rejected"]})
    impact = [r for r in runs if r["kind"] == "impact" and r["static_stiffness_N_per_m"]]
    t = np.array([r["temperature_C"] for r in impact])
    k = np.array([r["static_stiffness_N_per_m"] for r in impact])
    slope, intercept = np.polyfit(t, k, 1)
    fitted = intercept + slope * t
    r2 = 1 - np.sum((k - fitted) ** 2) / np.sum((k - k.mean()) ** 2)
    vib = {(r["speed_rpm"], round(r["temperature_C"])): r for r in runs if r["kind"] == "vibration"}
    changes = []
    for speed in (5000.0, 10000.0):
        for signal in ("disp_nose_x", "acc_front"):
            a, b = vib[(speed, 20)]["signals"][signal], vib[(speed, 40)]["signals"][signal]
            changes.append({"speed_rpm": speed, "signal": signal, "from_C": 20.0, "to_C": 40.0,
                            "rms_change_percent": 100 * (b["rms"] / a["rms"] - 1),
                            "peak_to_peak_change_percent":
                                100 * (b["peak_to_peak"] / a["peak_to_peak"] - 1)})
    return {
        "format": "rig-analysis", "format_version": 1, "session": "session.h5",
        "software": "bearing-rig 0.3.0", "runs": runs,
        "stiffness_trend": {"slope_N_per_m_per_C": float(slope),
                            "slope_ci95": [float(slope) * 0.93, float(slope) * 1.07],
                            "intercept_N_per_m": float(intercept), "r2": float(r2),
                            "n_points": len(impact), "temperature_range_C": [float(t.min()),
                                                                             float(t.max())],
                            "change_percent": float(100 * slope * np.ptp(t) /
                                                    (intercept + slope * t.min()))},
        "vibration_change": changes,
        "warnings": ["run-0028: no accepted hit: every hit was rejected"],
    }


def sdof_receptance(frequencies_Hz: np.ndarray, k: float, f_n: float, zeta: float) -> np.ndarray:
    r = frequencies_Hz / f_n
    return 1.0 / (k * (1 - r ** 2 + 2j * zeta * r))


def impact_detail(run: dict, seed: int = 0) -> ImpactDetail:
    """Arrays of one impact run: an SDOF receptance, its coherence, and a force trace of 10 hits."""
    rng = np.random.default_rng(seed)
    f = np.linspace(0.0, 3000.0, 1201)
    k = run["static_stiffness_N_per_m"] or K20_N_PER_M
    h = sdof_receptance(f, k, run["natural_frequency_Hz"] or 834.0, 0.021)
    coherence = np.clip(0.995 - 0.2 * np.exp(-((f - 834.0) / 30.0) ** 2), 0, 1)
    hit_t = run["temperature_C"] * 100.0 + np.arange(run["hits_detected"]) * 2.0
    peaks = 200.0 + rng.normal(0, 20, len(hit_t))
    rejected = {r["hit"]: r["reason"] for r in run["rejected"]}
    verdicts = [rejected.get(i, "accepted") for i in range(len(hit_t))]
    t = np.arange(hit_t[0] - 1.0, hit_t[-1] + 1.0, 1e-3)
    force = rng.normal(0, 0.05, t.size)
    for t0, p in zip(hit_t, peaks):
        force += p * np.exp(-(((t - t0) / 2e-3) ** 2))
    return ImpactDetail(run["run_id"], hit_t, peaks, verdicts, f, h, coherence, t, force)


def spectrum(run: dict, signal: str, lines: dict[str, float]) -> Spectrum:
    f = np.linspace(0.0, 5000.0, 4001)
    amplitude = 1e-9 * (1 + 10 * np.exp(-((f - lines["shaft_Hz"]) / 2.0) ** 2))
    unit = run["signals"][signal]["unit"] + "/√Hz"
    return Spectrum(run["run_id"], signal, unit, run["speed_rpm"], run["temperature_C"], f,
                    amplitude, dict(lines))


class ParsedReport(HTMLParser):
    """Images, tables (rows of cell texts), visible text and external references of a page."""

    def __init__(self) -> None:
        super().__init__()
        self.images: list[dict] = []
        self.tables: list[dict] = []
        self.text: list[str] = []
        self.external: list[str] = []
        self._cell: list[str] | None = None
        self._row: list[str] | None = None
        self._caption = False
        self._in_style = False

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "img":
            self.images.append(attrs)
        if tag in ("script", "link", "iframe") or (tag == "a" and not attrs.get("href", "#")
                                                   .startswith("#")):
            self.external.append(tag)
        if tag == "table":
            self.tables.append({"caption": "", "header": [], "rows": []})
        elif tag == "tr":
            self._row = []
        elif tag in ("td", "th"):
            self._cell = []
        elif tag == "caption":
            self._caption = True
        elif tag == "style":
            self._in_style = True

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._row.append("".join(self._cell).strip())
            self._cell = None
        elif tag == "tr" and self._row is not None:
            table = self.tables[-1]
            (table["rows"] if table["header"] else table["header"]).extend(
                [self._row] if table["header"] else self._row)
            self._row = None
        elif tag == "caption":
            self._caption = False
        elif tag == "style":
            self._in_style = False

    def handle_data(self, data):
        if self._in_style:
            return
        self.text.append(data)
        if self._cell is not None:
            self._cell.append(data)
        if self._caption:
            self.tables[-1]["caption"] += data


def parse_report(page: str) -> ParsedReport:
    parsed = ParsedReport()
    parsed.feed(page)
    return parsed


def assert_complete(parsed: ParsedReport, n_figures: int | None = None) -> None:
    """Every figure embedded as PNG, nothing fetched from elsewhere, every table filled, no nan."""
    import base64
    import re

    if n_figures is not None:
        assert len(parsed.images) == n_figures
    for image in parsed.images:
        prefix = "data:image/png;base64,"
        assert image["src"].startswith(prefix)
        assert base64.b64decode(image["src"][len(prefix):])[:8] == b"\x89PNG\r\n\x1a\n"
        assert image.get("alt")
    assert parsed.external == []
    for table in parsed.tables:
        assert table["caption"] and table["header"] and table["rows"], table["caption"]
        for row in table["rows"]:
            assert len(row) == len(table["header"]) and all(row), (table["caption"], row)
    assert not re.search(r"\bnan\b|\binf\b", " ".join(parsed.text), re.IGNORECASE)
