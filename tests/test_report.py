"""The report from a SCHEMA-section-2 result: every figure embedded, every table filled, no nan."""
from __future__ import annotations

import base64
import re

import numpy as np
import pytest
import report_fixtures as rf
from report_fixtures import ParsedReport, assert_complete, parse_report

from analysis import fit, report
from analysis.datasets import paper_figures

DEFECT_LINES_5000 = {"shaft_Hz": 83.33, "cage_Hz": 36.27, "bpfo_Hz": 616.7, "bpfi_Hz": 800.0,
                     "bsf_Hz": 305.8}


def _comparison(result: dict) -> fit.Comparison:
    data = fit.StiffnessData.from_result(result)
    constant = fit.Explanation(
        "ball-growth", "stiffness independent of temperature",
        lambda v, t: v["stiffness_N_per_m"] * np.ones_like(t),
        (fit.Parameter("stiffness_N_per_m", "N/m", 7e6, 7e6, 0.0),))
    return fit.compare([fit.linear_explanation(data), constant], data,
                       mechanisms=["linear", "ball-growth"])


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    result = rf.campaign_result()
    impact = {r["run_id"]: rf.impact_detail(r) for r in result["runs"]
              if r["kind"] == "impact" and r["static_stiffness_N_per_m"] is not None}
    vibration = [r for r in result["runs"] if r["kind"] == "vibration"][:2]
    inputs = report.ReportInputs(
        result, session=report.SessionInfo("session.h5", bearing="B7007C",
                                           created_utc="2026-12-12T08:00:00.000Z",
                                           software="bearing-rig 0.3.0",
                                           session_uuid="0b7c6a36-4f55-4f1e-9b5e-1f2d9a1c0d11",
                                           exit_status="success", plan={"name": "paper"}),
        comparison=_comparison(result), impact=impact,
        spectra=[rf.spectrum(r, "disp_nose_x", DEFECT_LINES_5000) for r in vibration],
        paper_model={"model_contact_angle_inner": -0.78, "model_contact_angle_outer": -0.69,
                     "model_contact_load_inner": 5.0, "model_contact_load_outer": 5.3,
                     "model_stiffness": 3.1})
    built = report.build_report(inputs)
    out = tmp_path_factory.mktemp("report")
    html_path = report.write_html(built, out / "report.html")
    parsed = ParsedReport()
    parsed.feed(html_path.read_text(encoding="utf-8"))
    return result, built, parsed, out


def test_every_figure_is_embedded_as_png(full) -> None:
    _, built, parsed, _ = full
    # hits and FRF of each of the 9 impact runs with a stiffness; trend and residuals; one
    # vibration figure; a spectra figure per speed (2); the paper comparison
    assert len(built.figures) == 2 * 9 + 2 + 1 + 2 + 1
    assert len(parsed.images) == len(built.figures)
    for image in parsed.images:
        prefix = "data:image/png;base64,"
        assert image["src"].startswith(prefix)
        png = base64.b64decode(image["src"][len(prefix):])
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
        assert image["alt"]
    assert parsed.external == []


def test_every_table_is_filled_and_there_is_no_nan(full) -> None:
    _, built, parsed, _ = full
    assert len(parsed.tables) == len(built.tables) >= 15
    for table in parsed.tables:
        assert table["caption"] and table["header"] and table["rows"], table["caption"]
        for row in table["rows"]:
            assert len(row) == len(table["header"]), table["caption"]
            assert all(cell for cell in row), (table["caption"], row)
    visible = " ".join(parsed.text)
    assert not re.search(r"\bnan\b|\binf\b", visible, re.IGNORECASE)


def test_a_null_value_shows_a_dash_beside_its_warning(full) -> None:
    _, _, parsed, _ = full
    estimates = next(t for t in parsed.tables if t["caption"].startswith("Stiffness estimates"))
    failed = next(row for row in estimates["rows"] if row[0] == "run-0028")
    assert failed[3] == report.DASH and failed[4] == report.DASH and failed[2] == "0 / 3"
    assert "run-0028: no accepted hit: every hit was rejected" in " ".join(parsed.text)
    good = next(row for row in estimates["rows"] if row[0] == "run-0001")
    assert report.DASH not in good[3:9]


def test_numbers_in_the_tables_are_the_results_numbers(full) -> None:
    result, _, parsed, _ = full
    estimates = next(t for t in parsed.tables if t["caption"].startswith("Stiffness estimates"))
    for run in (r for r in result["runs"] if r["kind"] == "impact"
                and r["static_stiffness_N_per_m"] is not None):
        row = next(row for row in estimates["rows"] if row[0] == run["run_id"])
        assert float(row[3]) == pytest.approx(run["static_stiffness_N_per_m"], rel=1e-3)
        assert float(row[1]) == pytest.approx(run["temperature_C"], abs=0.01)


def test_the_paper_is_set_beside_the_session(full) -> None:
    result, _, parsed, _ = full
    table = next(t for t in parsed.tables if t["caption"] == "Paper against this session")
    header = table["header"]
    col = {name: header.index(name) for name in ("quantity", "paper", "value", "difference",
                                                  "agreement", "where in the paper")}
    published = paper_figures()
    for figure in published.values():
        assert any(row[col["quantity"]] == figure.quantity for row in table["rows"]), figure.key
    slope_row = next(r for r in table["rows"]
                     if r[col["quantity"]] == published["stiffness_slope"].quantity)
    slope = result["stiffness_trend"]["slope_N_per_m_per_C"]
    assert float(slope_row[col["value"]]) == pytest.approx(slope, rel=1e-3)
    assert float(slope_row[col["difference"]]) == pytest.approx(slope - 2.0e4, rel=1e-2)
    assert slope_row[col["agreement"]] == "agrees (within the 95 % interval)"
    where = slope_row[col["where in the paper"]]
    assert "5.1" in where and "Fig. 9" in where

    def rows_of(key: str) -> list[list[str]]:
        return [r for r in table["rows"] if r[col["quantity"]] == published[key].quantity]

    assert len(rows_of("rms_change_5000rpm")) == 2    # beside both measured signals at 5000 rpm
    fe = rows_of("fe_vs_theory_inner")
    assert fe[0][col["agreement"]] == "reference only" and fe[0][col["value"]] == report.DASH


def test_the_fit_and_its_verdict_are_reported(full) -> None:
    _, _, parsed, _ = full
    visible = " ".join(parsed.text)
    assert "Verdict: the data support linear decisively over ball-growth" in visible
    parameters = next(t for t in parsed.tables if t["caption"].startswith("Fitted parameters"))
    slope_row = next(r for r in parameters["rows"] if r[0] == "linear" and r[1] == "slope")
    lo, hi = (float(x) for x in slope_row[4].split(" to "))
    assert lo < float(slope_row[3]) < hi


@pytest.mark.parametrize("paper, value, ci, word", [
    (2.0e4, 2.1e4, (1.9e4, 2.3e4), "agrees (within the 95 % interval)"),
    (2.0e4, 2.1e4, None, "agrees (within 10 %)"),
    (-61.2, -50.0, None, "close (within 30 %)"),
    (-61.2, -20.0, None, "differs"),
    (-61.2, 5.0, None, "opposite trend"),
])
def test_agreement_words(paper, value, ci, word) -> None:
    assert report.agreement(paper, value, ci) == word


def test_result_alone_lists_verdicts_and_says_what_is_missing(tmp_path) -> None:
    result = rf.campaign_result()
    result["runs"] = [r for r in result["runs"] if r["kind"] == "impact"][:3]
    result["vibration_change"] = []
    built = report.build_report(report.ReportInputs(result))
    page = report.render_html(built)
    parsed = ParsedReport()
    parsed.feed(page)
    hits = next(t for t in parsed.tables if t["caption"] == "run-0001: hits and their verdicts")
    assert [row[3] for row in hits["rows"]] == ["accepted"] * 3 + ["double hit"] + \
        ["accepted"] * 3 + ["overload"] + ["accepted"] * 2
    visible = " ".join(parsed.text)
    assert "no session file was available" in visible and "no model fit" in visible
    assert not re.search(r"\bnan\b", visible, re.IGNORECASE)
    for table in parsed.tables:
        assert table["rows"] and all(all(c for c in row) for row in table["rows"])


def test_pdf_has_the_same_content(full) -> None:
    _, built, _, out = full
    path = report.write_pdf(built, out / "report.pdf")
    data = path.read_bytes()
    assert data[:5] == b"%PDF-"
    pages = len(re.findall(rb"/Type\s*/Page[^s]", data))
    assert pages >= len(built.figures) + 2


def test_a_session_without_a_rig_description_reports_without_a_fit(tmp_path) -> None:
    from analysis_sessions import ImpactSpec, VibrationSpec, write_session

    session = tmp_path / "hand.h5"
    runs = []
    for t, k in ((20.0, 6.67e6), (40.0, 7.07e6)):
        runs += [ImpactSpec(t, k), VibrationSpec(t, 5000.0, 1e-6 * (1 - (t - 20) / 40), 0.5,
                                                 duration_s=1.0)]
    write_session(session, runs)
    inputs = report.gather(session)
    assert inputs.comparison is None and inputs.session.exit_status == "success"
    assert any("rig description not usable" in w for w in inputs.warnings)
    assert set(inputs.impact) == {"run-0001", "run-0003"}
    assert inputs.impact["run-0001"].verdicts == ["accepted"] * 6
    parsed = parse_report(report.render_html(report.build_report(inputs)))
    assert_complete(parsed)
    assert "no model fit" in " ".join(parsed.text)
