"""``rig inspect``, ``rig validate``, ``rig repair``: look at, check and mend session files."""
from __future__ import annotations

import math
import time
from collections import Counter
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import typer

from rig.console import console


def register(app: typer.Typer) -> None:
    @app.command("inspect")
    def inspect(
        path: Path = typer.Argument(..., help="Session file (.h5)."),
        follow: bool = typer.Option(False, "--follow", help="Live view while a recorder writes "
                                    "the file; ends when the session's exit status appears or "
                                    "on Ctrl-C."),
        interval: float = typer.Option(0.5, "--interval", min=0.05,
                                       help="--follow: seconds between updates."),
    ) -> int:
        """A readable summary of a session: file attributes, runs, signals, series, events."""
        from daq.store import open_session
        if follow:
            return _follow(path, interval)
        with open_session(path) as s:
            _print_summary(s)
        return 0

    @app.command("validate")
    def validate(path: Path = typer.Argument(..., help="Session file (.h5).")) -> int:
        """Check a session file against the contract (SCHEMA.md section 1); exit 2 if it fails."""
        from daq.store import FORMAT, FORMAT_VERSION
        from daq.store import validate as validate_file
        problems = validate_file(path)
        if not problems:
            typer.echo(f"{path}: valid {FORMAT} version {FORMAT_VERSION}")
            return 0
        for problem in problems:
            typer.echo(problem)
        typer.echo(f"error: {path}: {len(problems)} problem{'s' if len(problems) > 1 else ''}",
                   err=True)
        return 2

    @app.command("repair")
    def repair(path: Path = typer.Argument(..., help="Session file (.h5), repaired in place.")
               ) -> int:
        """Make a crashed session readable in place: clear the SWMR flags, cut every signal to
        its commit log, mark what never ended as failed; prints what it did."""
        from daq.store import repair as repair_file
        actions = repair_file(path)
        if not actions:
            typer.echo(f"{path}: healthy, nothing to repair")
            return 0
        for action in actions:
            typer.echo(action)
        typer.echo(f"{path}: repaired ({len(actions)} change{'s' if len(actions) > 1 else ''}, "
                   "recorded in its repair_log attribute)")
        return 0


# ---- inspect ----------------------------------------------------------------------------------
def _fmt(value: float, spec: str = ".6g", none: str = "-") -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return none
    return format(value, spec)


def _wide_console() -> Any:
    """The shared console on a terminal; into a pipe or file, wide enough not to cut cells."""
    from rich.console import Console
    return console if console.is_terminal else Console(width=max(console.width, 160))


def _print_summary(s: Any) -> None:
    from rich.table import Table
    console = _wide_console()
    a = s.attrs
    t0 = datetime.fromtimestamp(a.get("t0_ns", 0) / 1e9, tz=UTC)
    head = Table(title=f"session {s.path}", show_header=False, title_justify="left")
    head.add_column(style="bold")
    head.add_column()
    status = a.get("exit_status")
    for key, value in (("format", f"{a.get('format')} version {a.get('format_version')}"),
                       ("created", a.get("created_utc")), ("t0", t0.isoformat()),
                       ("software", a.get("software")), ("bearing", a.get("bearing")),
                       ("session", a.get("session_uuid")),
                       ("exit status", status if status else "[red]none (recorder died?)[/red]"),
                       ("reason", a.get("reason", ""))):
        if value:
            head.add_row(key, str(value))
    console.print(head)

    runs = Table(title="runs", title_justify="left")
    for col in ("run", "kind", "step", "setpoint °C", "speed rpm", "preload N", "start s",
                "duration s", "exit status"):
        runs.add_column(col, justify="right" if col not in ("run", "kind", "exit status")
                        else "left")
    for run in s.runs:
        runs.add_row(run.run_id, run.kind, str(run.step), _fmt(run.setpoint_temperature_C, ".1f"),
                     _fmt(run.speed_rpm, ".0f"), _fmt(run.preload_N, ".0f"),
                     _fmt(run.t_start_s, ".3f"), _fmt(run.t_end_s - run.t_start_s, ".3f"),
                     run.exit_status or "[red]none[/red]")
    console.print(runs)

    sigs = Table(title="signals", title_justify="left")
    for col in ("run", "signal", "role", "unit", "rate Hz", "samples", "duration s", "location",
                "direction"):
        sigs.add_column(col, justify="right" if col in ("rate Hz", "samples", "duration s")
                        else "left")
    for run in s.runs:
        for sig in run.signals.values():
            sigs.add_row(run.run_id, sig.name, sig.role, sig.unit, _fmt(sig.sample_rate_Hz, "g"),
                         str(len(sig)), _fmt(sig.duration_s, ".3f"), sig.location, sig.direction)
    console.print(sigs)

    if s.series_names:
        series = Table(title="series", title_justify="left")
        for col in ("series", "role", "unit", "samples", "t_s from", "t_s to", "min", "max",
                    "source"):
            series.add_column(col)
        for name in s.series_names:
            t, v = s.series_arrays(name)
            sa = s.series_attrs(name)
            series.add_row(name, sa.get("role", ""), sa.get("unit", ""), str(t.size),
                           _fmt(t[0] if t.size else None, ".3f"),
                           _fmt(t[-1] if t.size else None, ".3f"),
                           _fmt(float(v.min()) if v.size else None, ".4g"),
                           _fmt(float(v.max()) if v.size else None, ".4g"), sa.get("source", ""))
        console.print(series)

    counts: Counter[tuple[str, str]] = Counter()
    for kind in s.events()["kind"]:
        counts[("session", kind)] += 1
    for run in s.runs:
        for kind in run.events()["kind"]:
            counts[(run.run_id, kind)] += 1
    if counts:
        events = Table(title="events", title_justify="left")
        for col in ("where", "kind", "count"):
            events.add_column(col, justify="right" if col == "count" else "left")
        for (where, kind), n in sorted(counts.items()):
            events.add_row(where, kind, str(n))
        console.print(events)
    else:
        console.print("events: none")
    frames = s.can_frames()
    if frames.size or s.can_dbc is not None:
        console.print(f"CAN frames: {frames.size}")
    truths = [r for r in s.run_ids if s.truth(r) is not None]
    if truths:
        console.print(f"ground truth (simulated session) for {len(truths)} runs")
    for warning in s.warnings:
        console.print(f"[yellow]warning:[/yellow] {warning}", highlight=False)


# ---- inspect --follow -------------------------------------------------------------------------
def _levels(sig: Any) -> tuple[float, float]:
    """RMS and peak of the last second of committed samples."""
    import numpy as np
    n = len(sig)
    if n == 0:
        return math.nan, math.nan
    last = np.asarray(sig[max(0, n - round(sig.sample_rate_Hz)):n], dtype=np.float64)
    return float(np.sqrt(np.mean(last ** 2))), float(np.max(np.abs(last)))


def _live_table(s: Any) -> Any:
    from rich.table import Table
    status = s.attrs.get("exit_status")
    table = Table(title=f"{'exit status ' + status if status else 'recording'}: {s.path.name}",
                  title_justify="left")
    for col in ("run", "signal", "unit", "samples", "duration s", "RMS (1 s)", "peak (1 s)"):
        table.add_column(col, justify="left" if col in ("run", "signal", "unit") else "right")
    if s.runs:
        run = s.runs[-1]
        for sig in run.signals.values():
            rms, peak = _levels(sig)
            table.add_row(run.run_id, sig.name, sig.unit, str(len(sig)),
                          _fmt(sig.duration_s, ".2f"), _fmt(rms, ".4g"), _fmt(peak, ".4g"))
        hits = sum(int((r.events()["kind"] == "hit").sum()) for r in s.runs)
        table.caption = (f"{len(s.runs)} runs, current {run.run_id} ({run.kind}); hits: "
                         f"{int((run.events()['kind'] == 'hit').sum())} in this run, {hits} in all")
    for role in ("bearing_temperature", "ambient_temperature"):
        for name in s.series_by_role(role):
            t, v = s.series_arrays(name)
            if t.size:
                table.add_row("series", name, "degC", str(t.size), f"t={t[-1]:.1f}",
                              f"{v[-1]:.2f}", "")
    return table


def _follow(path: Path, interval: float) -> int:
    from rich.live import Live

    from daq.store import open_session
    with open_session(path, follow=True) as s, Live(_live_table(s), console=_wide_console(),
                                                     refresh_per_second=4) as live:
        try:
            while "exit_status" not in s.attrs:
                time.sleep(interval)
                if s.refresh():
                    live.update(_live_table(s))
        except KeyboardInterrupt:
            return 0
        live.update(_live_table(s))
    return 0
