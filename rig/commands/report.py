"""``rig report``, ``rig recommend`` and ``rig demo``: the model against the experiment."""
from __future__ import annotations

import time
from pathlib import Path

import typer

from rigsim.errors import ConfigError


def register(app: typer.Typer) -> None:
    @app.command("report")
    def report(
        source: Path = typer.Argument(..., help="A session file (.h5) or an analysis result (.json)."),
        out: Path = typer.Option(..., "--out", help="The report: one self-contained HTML file."),
        pdf: Path | None = typer.Option(None, "--pdf", help="Also write the same content as a PDF."),
        rig: Path | None = typer.Option(None, "--rig", help="Rig file for the model fit (default: "
                                        "the rig stored in the session)."),
    ) -> None:
        """Write the report: runs, stiffness and vibration trends, model fit, the paper beside it."""
        from rig.console import console, progress_callback

        written = _write_report(source, out, pdf, rig, progress_callback)
        for path in written:
            console.print(f"wrote {path}", markup=False, highlight=False)

    @app.command("recommend")
    def recommend(
        result: Path = typer.Argument(..., help="An analysis result (.json) of `rig analyze`."),
        target_stiffness: float | None = typer.Option(
            None, "--target-stiffness", help="Target static stiffness at the nose, N/m."),
        target_vibration_change: float | None = typer.Option(
            None, "--target-vibration-change",
            help="Target change of the vibration from the coldest run, percent (e.g. -50)."),
        speed: float | None = typer.Option(None, "--speed", help="Only this speed, rpm."),
        signal: str | None = typer.Option(None, "--signal", help="Only this vibration signal "
                                          "(default: the displacement signals)."),
        metric: str = typer.Option("rms", "--metric", help="rms or peak_to_peak."),
        rig: Path | None = typer.Option(None, "--rig", help="Rig file for the model fit (default: "
                                        "the rig stored in the session beside the result)."),
        max_temperature: float = typer.Option(80.0, "--max-temperature-C",
                                              help="Highest bearing temperature to consider, °C."),
    ) -> None:
        """Print the bearing temperature setpoint that reaches a stiffness or vibration target."""
        from analysis.report import recommend as recommend_setpoint
        from rig.console import console, progress_callback

        with progress_callback("fit") as callback:
            answers, warnings = recommend_setpoint(
                result, target_stiffness_N_per_m=target_stiffness,
                target_vibration_percent=target_vibration_change, rig=rig, speed_rpm=speed,
                signal=signal, metric=metric, max_temperature_C=max_temperature,
                progress=callback)
        for answer in answers:
            console.print(answer.message, markup=False, highlight=False)
            console.print(f"  basis: {answer.basis}", markup=False, highlight=False)
            for warning in answer.warnings:
                console.print(f"  warning: {warning}", markup=False, highlight=False)
        for warning in warnings:
            console.print(f"note: {warning}", markup=False, highlight=False)


def _write_report(source: Path, out: Path, pdf: Path | None, rig: Path | None,
                  progress_callback) -> list[Path]:
    from analysis import report as reporting

    if out.suffix.lower() not in (".html", ".htm"):
        raise ConfigError(f"--out {out}: the report is an HTML file (.html)")
    if not source.exists():
        raise ConfigError(f"{source}: no such file")
    with progress_callback("gather") as callback:
        inputs = reporting.gather(source, rig=rig, progress=callback)
    with progress_callback("report") as callback:
        built = reporting.build_report(inputs, progress=callback)
    written = []
    with progress_callback("html") as callback:
        written.append(reporting.write_html(built, out, progress=callback))
    if pdf is not None:
        with progress_callback("pdf") as callback:
            written.append(reporting.write_pdf(built, pdf, progress=callback))
    return written
