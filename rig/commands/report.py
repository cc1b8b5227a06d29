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
        target_stiffness: float | None = typer.Option(
            None, "--target-stiffness", help="Also give the setpoint for this stiffness, N/m."),
        target_vibration_change: float | None = typer.Option(
            None, "--target-vibration-change",
            help="Also give the setpoints for this vibration change from the coldest run, %."),
    ) -> None:
        """Write the report: runs, stiffness and vibration trends, model fit, the paper beside it."""
        from rig.console import console, progress_callback

        written = _write_report(source, out, pdf, rig, progress_callback,
                                targets=(target_stiffness, target_vibration_change))
        for path in written:
            console.print(f"wrote {path}", markup=False, highlight=False, soft_wrap=True)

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
        from analysis.report import load_result
        from analysis.report import recommend as recommend_setpoint
        from rig.console import console, progress_callback

        if target_stiffness is None and target_vibration_change is None:
            raise ConfigError("give --target-stiffness N_PER_M and/or "
                              "--target-vibration-change PERCENT")
        load_result(result)     # a bad file is one line, before any progress is drawn
        with progress_callback("fit") as callback:
            answers, warnings = recommend_setpoint(
                result, target_stiffness_N_per_m=target_stiffness,
                target_vibration_percent=target_vibration_change, rig=rig, speed_rpm=speed,
                signal=signal, metric=metric, max_temperature_C=max_temperature,
                progress=callback)
        for answer in answers:
            console.print(answer.message, markup=False, highlight=False, soft_wrap=True)
            console.print(f"  basis: {answer.basis}", markup=False, highlight=False, soft_wrap=True)
            for warning in answer.warnings:
                console.print(f"  warning: {warning}", markup=False, highlight=False, soft_wrap=True)
        for warning in warnings:
            console.print(f"note: {warning}", markup=False, highlight=False, soft_wrap=True)


    @app.command("demo")
    def demo(
        outdir: Path = typer.Argument(Path("rig-demo"), help="Folder for the session, the result "
                                      "and the report (created; the demo's files are replaced)."),
        plan: str = typer.Option("paper", "--plan", help="A shipped plan (paper, paper-fine, "
                                 "quick) or a plan file."),
        rig: Path | None = typer.Option(None, "--rig", help="Rig file (default: the default rig)."),
        seed: int = typer.Option(0, "--seed", help="Seed of the software rig."),
        pdf: bool = typer.Option(False, "--pdf", help="Also write report.pdf."),
    ) -> None:
        """Simulate the paper's campaign on the software rig, analyse it, fit it, write the report."""
        from rig.console import console, progress_callback

        started = time.perf_counter()
        paths = _demo(outdir, plan, rig, seed, pdf, progress_callback)
        elapsed = time.perf_counter() - started
        for label, path in paths.items():
            console.print(f"{label}: {path}", markup=False, highlight=False, soft_wrap=True)
        console.print(f"demo done in {elapsed:.0f} s; open {paths['report']} in a browser",
                      markup=False, highlight=False, soft_wrap=True)


def _demo(outdir: Path, plan_name: str, rig: Path | None, seed: int, pdf: bool,
          progress_callback) -> dict[str, Path]:
    """The demo's three stages through the project's own library entry points."""
    from analysis import report as reporting
    from analysis.session import analyze_session, write_json
    from daq.plan import load_plan, shipped_plan_path
    from daq.recorder import Recorder
    from daq.sources import open_source

    plan_path = Path(plan_name)
    plan = load_plan(plan_path if plan_path.suffix == ".toml" else shipped_plan_path(plan_name))
    try:
        outdir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{outdir}: cannot create the demo folder ({exc.strerror})") from None
    session = outdir / "session.h5"
    result_path = outdir / "result.json"
    report_path = outdir / "report.html"
    source = open_source("sim", rig_path=None if rig is None else str(rig), seed=seed)
    description = source.description()
    with progress_callback(f"acquire ({plan.name})") as callback:
        recorder = Recorder([source], session, overwrite=True, rig_description=description,
                            bearing=description.get("rig", {}).get("bearing"), progress=callback)
        summary = recorder.record_plan(plan)
    if summary.exit_status != "success":
        raise ConfigError(f"the simulated acquisition ended with {summary.exit_status}: "
                          f"{summary.reason}")
    with progress_callback("analyze") as callback:
        analysed = analyze_session(session, callback=callback)
    write_json(analysed, result_path)
    with progress_callback("fit") as callback:
        inputs = reporting.gather(session, session_result=analysed, progress=callback)
    with progress_callback("report") as callback:
        built = reporting.build_report(inputs, progress=lambda f, m: callback(0.3 * f, m))
        reporting.write_html(built, report_path, progress=lambda f, m: callback(0.3 + 0.7 * f, m))
    paths = {"session": session, "result": result_path, "report": report_path}
    if pdf:
        with progress_callback("pdf") as callback:
            paths["pdf"] = reporting.write_pdf(built, outdir / "report.pdf", progress=callback)
    return paths


def _write_report(source: Path, out: Path, pdf: Path | None, rig: Path | None,
                  progress_callback, targets=(None, None)) -> list[Path]:
    from analysis import report as reporting

    if out.suffix.lower() not in (".html", ".htm"):
        raise ConfigError(f"--out {out}: the report is an HTML file (.html)")
    if not source.exists():
        raise ConfigError(f"{source}: no such file")
    with progress_callback("gather") as callback:
        inputs = reporting.gather(source, rig=rig, progress=callback)
    if any(t is not None for t in targets):
        reporting.add_recommendations(inputs, target_stiffness_N_per_m=targets[0],
                                      target_vibration_percent=targets[1])
    with progress_callback("report") as callback:
        built = reporting.build_report(inputs, progress=callback)
    written = []
    with progress_callback("html") as callback:
        written.append(reporting.write_html(built, out, progress=callback))
    if pdf is not None:
        with progress_callback("pdf") as callback:
            written.append(reporting.write_pdf(built, pdf, progress=callback))
    return written
