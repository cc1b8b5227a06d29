"""BearingGeometry: validation limits, presets, TOML files."""
from __future__ import annotations

import dataclasses
import math

import pytest

from rigsim.bearing import BearingGeometry, preset, solve
from rigsim.errors import BadFileError, ConfigError, GeometryError

GOOD = {"ball_diameter_m": 6.5e-3, "pitch_diameter_m": 48.51e-3, "ball_count": 17,
            "inner_groove_radius_m": 3.705e-3, "outer_groove_radius_m": 3.510e-3,
            "free_contact_angle_deg": 15.0}


def test_b7007c_preset_is_table_1_with_the_pitch_diameter_fixed():
    g = preset("B7007C")
    assert (g.ball_diameter_m, g.ball_count, g.free_contact_angle_deg) == (6.5e-3, 17, 15.0)
    assert (g.inner_groove_radius_m, g.outer_groove_radius_m) == (3.705e-3, 3.510e-3)
    assert g.pitch_diameter_m == 48.51e-3
    assert (g.youngs_modulus_Pa, g.poisson_ratio, g.density_kg_per_m3) == (206e9, 0.3, 7850.0)
    assert g.ball_expansion_per_K == 11.7e-6
    assert g.inner_conformity == pytest.approx(0.570) and g.outer_conformity == pytest.approx(0.540)
    assert g.balls_fit


def test_table1_verbatim_needs_the_flag():
    with pytest.raises(GeometryError, match=r"do not fit.*35\.3"):
        preset("B7007C-table1")
    g = preset("B7007C-table1", allow_impossible_geometry=True)
    assert g.pitch_diameter_m == 24.255e-3 and not g.balls_fit
    assert solve(g, speed_rpm=5000.0).converged   # the paper's own numbers can be compared


def test_unknown_preset():
    with pytest.raises(ConfigError, match="unknown bearing 'B7008C'"):
        preset("B7008C")


@pytest.mark.parametrize("change, match", [
    ({"inner_groove_radius_m": 3.25e-3}, "inner groove conformity"),
    ({"outer_groove_radius_m": 3.0e-3}, "outer groove conformity"),
    ({"free_contact_angle_deg": 60.0}, r"\[0, 60\)"),
    ({"free_contact_angle_deg": -1.0}, r"\[0, 60\)"),
    ({"pitch_diameter_m": 30e-3}, "do not fit"),
    ({"ball_diameter_m": 0.0}, "ball_diameter_m"),
    ({"ball_diameter_m": -6.5e-3}, "ball_diameter_m"),
    ({"ball_count": 2}, "ball_count"),
    ({"youngs_modulus_Pa": 0.0}, "youngs_modulus_Pa"),
    ({"poisson_ratio": 0.5}, "poisson_ratio"),
    ({"poisson_ratio": 0.0}, "poisson_ratio"),
    ({"density_kg_per_m3": -1.0}, "density"),
    ({"radial_clearance_m": -1e-6}, "radial_clearance_m"),
    ({"radial_clearance_m": 1e-5}, "disagree"),
    ({"pitch_diameter_m": 6.5e-3}, "pitch_diameter_m"),
])
def test_impossible_geometry_names_the_limit(change, match):
    with pytest.raises(GeometryError, match=match):
        BearingGeometry(**(GOOD | change))


def test_clearance_and_free_angle_are_one_thing():
    # Harris: cos(alpha_0) = 1 - P_d / (2 A)
    g = BearingGeometry(**GOOD)
    a = g.curvature_centre_distance_m
    assert g.diametral_clearance_m == pytest.approx(2 * a * (1 - math.cos(math.radians(15.0))))
    same = BearingGeometry(**(GOOD | {"free_contact_angle_deg": 0.0,
                                          "radial_clearance_m": g.diametral_clearance_m}))
    assert math.degrees(same.free_contact_angle_rad) == pytest.approx(15.0, rel=1e-12)
    assert same.axial_play_m == pytest.approx(a * math.sin(math.radians(15.0)))
    # the curvature centres, centred: radial distance A cos(alpha_0)
    assert g.inner_centre_radius_m - g.outer_centre_radius_m == pytest.approx(
        a * math.cos(math.radians(15.0)), rel=1e-12)


def test_from_toml(tmp_path):
    path = tmp_path / "b.toml"
    path.write_text('[bearing]\nname = "mine"\nball_diameter_m = 6.5e-3\npitch_diameter_m = 48.51e-3\n'
                    "ball_count = 17\ninner_conformity = 0.52\nouter_conformity = 0.53\n"
                    "free_contact_angle_deg = 25\n")
    g = BearingGeometry.from_toml(path)
    assert g.name == "mine" and g.inner_groove_radius_m == pytest.approx(0.52 * 6.5e-3)
    assert g == dataclasses.replace(g)


@pytest.mark.parametrize("text, error, match", [
    ("[bearing\n", BadFileError, "not valid TOML"),
    ("[bearing]\nball_diameter_m = 6.5e-3\n", ConfigError, "missing key 'pitch_diameter_m'"),
    (('[bearing]\nball_diameter_m = "big"\npitch_diameter_m = 0.05\nball_count = 17\n'
     "inner_groove_radius_m = 3.7e-3\nouter_groove_radius_m = 3.5e-3\n"), ConfigError,
     "ball_diameter_m must be a number"),
    (("[bearing]\nball_diameter_m = 6.5e-3\npitch_diameter_m = 0.05\nball_count = 17.5\n"
     "inner_groove_radius_m = 3.7e-3\nouter_groove_radius_m = 3.5e-3\n"), ConfigError, "ball_count"),
    (("[bearing]\nball_diameter_m = 6.5e-3\npitch_diameter_m = 0.05\nball_count = 17\n"
     "inner_groove_radius_m = 3.7e-3\nouter_groove_radius_m = 3.5e-3\nwidth_m = 0.014\n"),
     ConfigError, "unknown key 'width_m'"),
    (("[bearing]\nball_diameter_m = 6.5e-3\npitch_diameter_m = 0.02\nball_count = 17\n"
     "inner_groove_radius_m = 3.7e-3\nouter_groove_radius_m = 3.5e-3\n"), GeometryError, "do not fit"),
])
def test_bad_toml(tmp_path, text, error, match):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(error, match=match):
        BearingGeometry.from_toml(path)


def test_missing_toml(tmp_path):
    with pytest.raises(BadFileError, match="no such geometry file"):
        BearingGeometry.from_toml(tmp_path / "none.toml")
