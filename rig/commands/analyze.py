"""``rig analyze``: sessions -> the analysis result (SCHEMA.md section 2), CSV and UFF 58 files."""
from __future__ import annotations

from pathlib import Path

import typer

from rigsim.errors import ConfigError, RigError


def _pair(text: str | None, option: str) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"{option} {text!r}: expected LO,HI in Hz, e.g. 5,2000") from None
    return lo, hi


def _zones(text: str | None) -> tuple[float, float, float] | None:
    if text is None:
        return None
    try:
        ab, bc, cd = (float(v) * 1e-3 for v in text.split(","))   # mm/s on the command line
    except ValueError:
        raise ConfigError(f"--zones {text!r}: expected A/B,B/C,C/D in mm/s, e.g. 0.71,1.8,4.5") \
            from None
    if not 0 < ab < bc < cd:
        raise ConfigError(f"--zones {text!r}: boundaries must be positive and increasing")
    return ab, bc, cd


def register(app: typer.Typer) -> None:
    @app.command("analyze")
    def analyze(
        sessions: list[Path] = typer.Argument(..., help="Session files (.h5) or folders of them."),
        out: Path | None = typer.Option(None, "--out", help="Result JSON file (one session) or "
                                        "folder (several); without it one result goes to stdout."),
        csv: Path | None = typer.Option(None, "--csv", help="Folder for the runs/hits/vibration CSV tables."),
        uff: Path | None = typer.Option(None, "--uff", help="Folder for UFF 58 files of the averaged FRFs."),
        band: str | None = typer.Option(None, "--band", help="FRF analysis band LO,HI in Hz (default 5,2000)."),
        estimator: str = typer.Option("H1", "--estimator", help="FRF estimator: H1 or H2."),
        jobs: int = typer.Option(1, "--jobs", min=1, help="Sessions analysed in parallel processes."),
        velocity_band: str | None = typer.Option(None, "--velocity-band",
                                                 help="Velocity RMS band LO,HI in Hz (default 10,1000)."),
        zones: str | None = typer.Option(None, "--zones", help="ISO 20816 zone boundaries A/B,B/C,C/D "
                                         "in mm/s for the velocity RMS."),
        from_C: float | None = typer.Option(None, "--from-C", help="Vibration change from this "
                                            "temperature (default: the coolest run)."),
        to_C: float | None = typer.Option(None, "--to-C", help="... to this temperature "
                                          "(default: 20 K above the first)."),
        seed: int = typer.Option(0, "--seed", help="Seed of the bootstrap interval."),
    ) -> None:
        """Analyse sessions: impact stiffness, vibration metrics, trends (read-only on the sessions)."""
        import json

        from analysis.session import (
            AnalysisSettings,
            analyze_sessions,
            session_paths,
            with_options,
            write_csv,
            write_json,
            write_uff,
        )
        from rig.console import err_console, progress_callback

        if estimator not in ("H1", "H2"):
            raise ConfigError(f"--estimator {estimator!r}: use H1 or H2")
        settings = with_options(AnalysisSettings(), band_Hz=_pair(band, "--band"),
                                estimator=estimator,
                                velocity_band_Hz=_pair(velocity_band, "--velocity-band"),
                                zone_boundaries_m_per_s=_zones(zones), from_C=from_C, to_C=to_C,
                                seed=seed)
        settings.check()
        paths = session_paths(sessions)
        if len(paths) > 1 and out is not None and out.suffix.lower() == ".json":
            raise ConfigError(f"--out {out}: {len(paths)} sessions need a folder, not a .json file")
        with progress_callback("analyze") as callback:
            results = analyze_sessions(paths, settings, jobs=jobs, callback=callback)
        if len(paths) == 1 and isinstance(results[0], RigError):
            raise results[0]
        failed = 0
        for path, result in zip(paths, results, strict=True):
            if isinstance(result, RigError):
                err_console.print(f"error: {path}: {result}", markup=False, highlight=False)
                failed += 1
                continue
            for line in result.warnings + [w for r in result.runs for w in r.warnings]:
                err_console.print(f"warning: {line}", markup=False, highlight=False)
            _summary(err_console, result)
            if out is None and len(paths) == 1:
                typer.echo(json.dumps(result.to_dict(), indent=2, allow_nan=False))
            elif out is not None:
                target = out if len(paths) == 1 and out.suffix.lower() == ".json" else \
                    out / f"{path.stem}.analysis.json"
                target.parent.mkdir(parents=True, exist_ok=True)
                write_json(result, target)
                err_console.print(f"wrote {target}", markup=False, highlight=False)
            if csv is not None:
                for written in write_csv(result, csv):
                    err_console.print(f"wrote {written}", markup=False, highlight=False)
            if uff is not None:
                for written in write_uff(result, uff):
                    err_console.print(f"wrote {written}", markup=False, highlight=False)
        if len(paths) > 1 and out is None:
            err_console.print("note: several sessions and no --out: results were not saved",
                              markup=False, highlight=False)
        if failed:
            raise typer.Exit(code=2)


def _summary(console, result) -> None:
    from rich.table import Table

    table = Table(title=result.session, show_lines=False)
    for col in ("run", "kind", "T degC", "rpm", "hits used", "k static N/um", "f1 Hz", "zeta %"):
        table.add_column(col)
    for run in result.to_dict()["runs"]:
        def fmt(key, scale=1.0, digits=4, run=run):
            v = run.get(key)
            return "-" if v is None else f"{v * scale:.{digits}g}"
        hits = f"{run['hits_used']}/{run['hits_detected']}" if run.get("hits_detected") is not None \
            else "-"
        table.add_row(run["run_id"], run["kind"], fmt("temperature_C"), fmt("speed_rpm"),
                      hits if run["kind"] == "impact" else "", fmt("static_stiffness_N_per_m", 1e-6),
                      fmt("natural_frequency_Hz"), fmt("damping_ratio", 100, 3))
    console.print(table)
