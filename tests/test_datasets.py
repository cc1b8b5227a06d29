"""The shipped data: the paper's figures with their provenance, and the sample-session loader."""
from __future__ import annotations

import re

import pytest

from analysis import datasets
from rigsim.errors import BadFileError

# What the paper prints (sections 2.3, 3.2, 5 and 6), typed here from the list, not read
# back from the data file: the file must agree with it.
PUBLISHED = {
    "stiffness_slope": (2.0e4, "N/m/degC"),
    "stiffness_change_40K": (12.0, "%"),
    "rms_change_10000rpm": (-61.2, "%"),
    "rms_change_5000rpm": (-65.1, "%"),
    "p2p_change_10000rpm": (-60.0, "%"),
    "p2p_change_5000rpm": (-63.1, "%"),
    "contact_angle_inner_change": (-0.8, "deg"),
    "contact_angle_outer_change": (-0.7, "deg"),
    "contact_load_inner_change": (5.2, "%"),
    "contact_load_outer_change": (5.1, "%"),
    "bearing_stiffness_change": (4.3, "%"),
    "fe_vs_theory_inner": (2.7, "%"),
    "fe_vs_theory_outer": (3.9, "%"),
}


def test_every_published_figure_is_there_with_its_value_and_unit() -> None:
    figures = datasets.paper_figures()
    assert set(figures) == set(PUBLISHED)
    for key, (value, unit) in PUBLISHED.items():
        assert figures[key].value == pytest.approx(value, abs=1e-12), key
        assert figures[key].unit == unit, key


def test_provenance_is_complete_and_consistent() -> None:
    for figure in datasets.paper_figures().values():
        assert figure.section and figure.figure.startswith(("Fig.", "Table")) and figure.meaning
        anchor = re.fullmatch(r"page-(\d+)-\d+", figure.page_anchor)
        assert anchor and int(anchor.group(1)) + 1 == figure.page, figure.key
        # the printed number is in the quoted sentence, and it is the stored magnitude
        number = float(re.search(r"[\d.]+", figure.as_printed).group())
        if "10^5" in figure.as_printed:
            number *= 1e5
        assert abs(figure.value) == pytest.approx(number), figure.key
        assert figure.kind in datasets.KINDS
        assert figure.provenance.startswith("section ")


def test_vibration_figures_carry_their_conditions() -> None:
    figures = datasets.paper_figures()
    for key in ("rms_change_10000rpm", "p2p_change_10000rpm"):
        assert figures[key].conditions == {"speed_rpm": 10000.0, "from_C": 20.0, "to_C": 40.0}
    for key in ("rms_change_5000rpm", "p2p_change_5000rpm"):
        assert figures[key].speed_rpm == 5000.0
    assert figures["bearing_stiffness_change"].conditions == {
        "speed_rpm": 5000.0, "preload_N": 300.0, "delta_T_C": 40.0}


def test_a_malformed_figures_file_is_one_clear_error(tmp_path) -> None:
    good = datasets.PAPER_FIGURES_FILE.read_text()
    cases = {
        "missing.toml": None,
        "not_toml.toml": "[[figure]\nkey = ",
        "no_value.toml": good.replace("value = 2.0e4\n", "", 1),
        "bad_kind.toml": good.replace('kind = "experiment"', 'kind = "guess"', 1),
        "unknown_key.toml": good.replace("value = 2.0e4\n", "value = 2.0e4\nvalu = 1\n", 1),
        "not_quoted.toml": good.replace('as_printed = "12%"', 'as_printed = "13%"', 1),
    }
    expected = {"missing.toml": "no such paper figures file", "not_toml.toml": "not valid TOML",
                "no_value.toml": "missing key 'value'", "bad_kind.toml": "'kind'",
                "unknown_key.toml": "unknown key 'valu'", "not_quoted.toml": "not in the quote"}
    for name, text in cases.items():
        file = tmp_path / name
        if text is not None:
            file.write_text(text)
        with pytest.raises(BadFileError, match=expected[name]) as info:
            datasets.paper_figures(file)
        assert "\n" not in str(info.value) and name in str(info.value)


def test_unknown_or_absent_dataset_is_a_bad_file_error(tmp_path) -> None:
    with pytest.raises(BadFileError, match="unknown dataset 'nope'.*paper-campaign"):
        datasets.path("nope")
    with pytest.raises(BadFileError, match="paper-campaign.h5 does not exist"):
        datasets.path("paper-campaign", datasets_dir=tmp_path)
    (tmp_path / "paper-campaign.h5").write_bytes(b"")
    assert datasets.path("paper-campaign", datasets_dir=tmp_path) == tmp_path / "paper-campaign.h5"
    assert "paper-campaign" in datasets.names() and datasets.describe("paper-campaign")


def test_the_shipped_campaign_is_a_valid_small_session_with_its_result() -> None:
    import json

    from daq.store import open_session, validate

    session = datasets.path("paper-campaign")
    assert session.stat().st_size <= 20e6
    assert validate(session) == []
    with open_session(session) as s:
        assert s.attrs["exit_status"] == "success" and s.attrs["bearing"] == "B7007C"
        assert s.attrs["rig"]["preload"]["mode"] in ("rigid", "elastic", "spring")
        impact = [r for r in s.runs if r.kind == "impact"]
        vibration = [r for r in s.runs if r.kind == "vibration"]
        assert [r.setpoint_temperature_C for r in impact] == [20.0, 30.0, 40.0, 50.0, 60.0]
        assert sorted({r.speed_rpm for r in vibration}) == [5000.0, 10000.0]
        assert all(s.truth(r.run_id) for r in impact)
    result = json.loads((session.parent / "paper-campaign.json").read_text())
    assert result["format"] == "rig-analysis" and result["session"] == session.name
    assert result["stiffness_trend"]["n_points"] == 5
