"""The project's shipped data: sample sessions and the paper's published figures.

- :func:`path` finds a shipped session file by name (``path("paper-campaign")``). Sessions live in
  the repository's ``datasets/`` folder (they are too large for the wheel, and ``rig analyze`` /
  ``rig report`` take them as ordinary files); an installation without that folder gets a
  :class:`~rigsim.errors.BadFileError` saying where it looked.
- :func:`paper_figures` reads ``analysis/data/paper_figures.toml``, shipped inside the package:
  every number the paper publishes that this project can set beside its own, with section, page,
  figure, the quoted sentence, what it means and its unit.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from rigsim.errors import BadFileError
from rigsim.tomlfile import read_toml

DATASETS_DIR = Path(__file__).resolve().parents[1] / "datasets"
PAPER_FIGURES_FILE = Path(__file__).resolve().parent / "data" / "paper_figures.toml"

# The shipped sessions: name -> (file name, one line on what it is)
_SESSIONS: dict[str, tuple[str, str]] = {
    "paper-campaign": (
        "paper-campaign.h5",
        "simulated campaign on the default rig: impact and vibration runs from 20 to 60 C",
    ),
}


def names() -> list[str]:
    """The names :func:`path` knows."""
    return list(_SESSIONS)


def describe(name: str) -> str:
    """One line saying what the dataset ``name`` is."""
    return _entry(name)[1]


def path(name: str, *, datasets_dir: Path | None = None) -> Path:
    """The file of the shipped dataset ``name``; BadFileError when unknown or not present."""
    file_name, _ = _entry(name)
    folder = DATASETS_DIR if datasets_dir is None else Path(datasets_dir)
    candidate = folder / file_name
    if not candidate.is_file():
        raise BadFileError(
            f"dataset {name!r} not found: {candidate} does not exist (the shipped sessions live in "
            "the repository's datasets/ folder; install from a source checkout)"
        )
    return candidate


def _entry(name: str) -> tuple[str, str]:
    try:
        return _SESSIONS[name]
    except KeyError:
        raise BadFileError(f"unknown dataset {name!r}; known: {', '.join(_SESSIONS)}") from None


# ---- the paper's published figures ------------------------------------------------------------

KINDS = ("experiment", "simulation")
COMPARES = (
    "stiffness_slope", "stiffness_change", "rms_change", "p2p_change",
    "model_contact_angle_inner", "model_contact_angle_outer",
    "model_contact_load_inner", "model_contact_load_outer", "model_stiffness", "fe_vs_theory",
)
_REQUIRED = ("key", "quantity", "value", "unit", "as_printed", "kind", "compare",
             "section", "figure", "page", "page_anchor", "quote", "meaning")
_CONDITIONS = ("speed_rpm", "preload_N", "delta_T_C", "from_C", "to_C")


@dataclass(frozen=True)
class PaperFigure:
    """One published number with its provenance (fields as in ``paper_figures.toml``)."""

    key: str
    quantity: str
    value: float
    unit: str
    as_printed: str
    kind: str
    compare: str
    section: str
    figure: str
    page: int
    page_anchor: str
    quote: str
    meaning: str
    conditions: dict[str, float] = field(default_factory=dict)  # speed_rpm, from_C, ... when given

    @property
    def speed_rpm(self) -> float | None:
        return self.conditions.get("speed_rpm")

    @property
    def provenance(self) -> str:
        """``section 5.1, Fig. 9, p. 10`` — for a table cell."""
        return f"section {self.section}, {self.figure}, p. {self.page}"


def paper_figures(file: Path | None = None) -> dict[str, PaperFigure]:
    """The paper's published figures, keyed by ``key`` in the file's order.

    Raises BadFileError for a missing or malformed file, naming the entry and the key.
    """
    source = PAPER_FIGURES_FILE if file is None else Path(file)
    document = read_toml(source, "paper figures file")
    entries = document.get("figure")
    if not isinstance(entries, list) or not entries:
        raise BadFileError(f"{source}: no [[figure]] entries")
    figures: dict[str, PaperFigure] = {}
    for index, entry in enumerate(entries):
        figure = _parse_figure(source, index, entry)
        if figure.key in figures:
            raise BadFileError(f"{source}: figure {index}: duplicate key {figure.key!r}")
        figures[figure.key] = figure
    return figures


def _parse_figure(source: Path, index: int, entry: dict) -> PaperFigure:
    where = f"{source}: figure {index}"
    missing = [key for key in _REQUIRED if key not in entry]
    if missing:
        raise BadFileError(f"{where}: missing key {missing[0]!r}")
    unknown = set(entry) - set(_REQUIRED) - set(_CONDITIONS)
    if unknown:
        raise BadFileError(f"{where}: unknown key {min(unknown)!r}")
    value = entry["value"]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise BadFileError(f"{where}: 'value' must be a finite number, got {value!r}")
    if entry["kind"] not in KINDS:
        raise BadFileError(f"{where}: 'kind' must be one of {KINDS}, got {entry['kind']!r}")
    if entry["compare"] not in COMPARES:
        raise BadFileError(f"{where}: 'compare' {entry['compare']!r} is not one of {COMPARES}")
    if not isinstance(entry["page"], int) or entry["page"] < 1:
        raise BadFileError(f"{where}: 'page' must be a positive integer, got {entry['page']!r}")
    if entry["as_printed"] not in entry["quote"]:
        raise BadFileError(f"{where}: 'as_printed' {entry['as_printed']!r} is not in the quote")
    conditions = {}
    for key in _CONDITIONS:
        if key in entry:
            if isinstance(entry[key], bool) or not isinstance(entry[key], (int, float)):
                raise BadFileError(f"{where}: {key!r} must be a number, got {entry[key]!r}")
            conditions[key] = float(entry[key])
    text = {key: str(entry[key]) for key in _REQUIRED if key not in ("value", "page")}
    return PaperFigure(value=float(value), page=entry["page"], conditions=conditions, **text)
