"""``rig model``: the bearing model's contact angles, loads and stiffness over speed and temperature."""
from __future__ import annotations

from pathlib import Path

import typer

from rigsim.errors import ConfigError


def _numbers(option: str, text: str) -> list[float]:
    """``"0,10,20"`` -> [0.0, 10.0, 20.0]; ConfigError naming the option and the bad item."""
    items = [item.strip() for item in text.split(",")]
    if not items or any(item == "" for item in items):
        raise ConfigError(f"{option}: {text!r} is not a comma-separated list of numbers")
    values = []
    for item in items:
        try:
            values.append(float(item))
        except ValueError:
            raise ConfigError(f"{option}: {item!r} is not a number")
    return values


def register(app: typer.Typer) -> None:
    @app.command("model")
    def model(
        bearing: str = typer.Option(None, "--bearing", help="Preset: B7007C (default) or B7007C-table1."),
        geometry: Path = typer.Option(None, "--geometry", help="Bearing geometry TOML file (keys as in rigsim/bearings/B7007C.toml)."),
        allow_impossible_geometry: bool = typer.Option(
            False, "--allow-impossible-geometry", help="Accept balls that do not fit on the pitch circle."),
        preload: float = typer.Option(300.0, "--preload", help="Axial preload, N (reference in rigid/elastic)."),
        mode: str = typer.Option("spring", "--mode", help="Preload: spring | rigid | elastic."),
        spring_rate: float = typer.Option(None, "--spring-rate", help="Preload spring rate, N/m (elastic mode)."),
        radial_load: float = typer.Option(0.0, "--radial-load", help="Radial load on the inner ring, N."),
        axial_offset: float = typer.Option(
            0.0, "--axial-offset", help="Axial approach imposed from outside (thermal interference), m."),
        reference_speed: float = typer.Option(
            None, "--reference-speed",
            help="Rigid/elastic reference: rings set at this speed without radial load, rpm "
            "(default: each speed and the same radial load; 0: set at standstill)."),
        speed: str = typer.Option("5000,10000", "--speed", help="Shaft speeds, rpm, comma-separated."),
        delta_t: str = typer.Option("0,10,20,30,40", "--delta-t", help="Ball temperature rises, K, comma-separated."),
        ball_expansion: float = typer.Option(None, "--ball-expansion", help="Ball expansion coefficient, 1/K."),
        json_output: bool = typer.Option(False, "--json", help="Print the SCHEMA section 3 JSON list instead of a table."),
        plot: Path = typer.Option(None, "--plot", help="Draw the paper's Fig. 5 panels into this PNG file."),
    ) -> None:
        """Solve the bearing model (Jones-Harris) for every speed x temperature rise."""
        import dataclasses
        import json
        import warnings

        import numpy as np

        from rig.console import console, err_console
        from rigsim.bearing import BearingGeometry, ConvergenceWarning, preset, solve

        if bearing is not None and geometry is not None:
            raise ConfigError("give --bearing or --geometry, not both")
        if geometry is not None:
            geom = BearingGeometry.from_toml(geometry, allow_impossible_geometry=allow_impossible_geometry)
        else:
            geom = preset(bearing or "B7007C", allow_impossible_geometry=allow_impossible_geometry)
        if ball_expansion is not None:
            geom = dataclasses.replace(geom, ball_expansion_per_K=ball_expansion)
        speeds = np.array(_numbers("--speed", speed))
        rises = np.array(_numbers("--delta-t", delta_t))
        from contextlib import nullcontext

        from rig.console import progress_callback

        big = speeds.size * rises.size > 2000      # a bar only where there is something to wait for
        with warnings.catch_warnings(record=True) as caught, \
                (progress_callback("bearing model") if big else nullcontext()) as callback:
            warnings.simplefilter("always", ConvergenceWarning)
            state = solve(geom, speed_rpm=speeds[:, None], delta_T_C=rises[None, :], preload_N=preload,
                          mode=mode, spring_rate_N_per_m=spring_rate, radial_load_N=radial_load,
                          axial_offset_m=axial_offset, reference_speed_rpm=reference_speed,
                          reference_radial_load_N=None if reference_speed is None else 0.0,
                          callback=callback)
        for warning in caught:
            err_console.print(f"warning: {warning.message}")

        if json_output:
            print(json.dumps(state.to_records(), indent=1))
        else:
            from rich.console import Console

            # thirteen numeric columns do not fit in 80 characters: never squash the numbers
            out = console if console.width >= 130 else Console(width=130)
            out.print(_table(state, geom))
        if plot is not None:
            _plot(state, geom, plot, preload)
            err_console.print(f"wrote {plot}")


def _table(state, geom):
    import numpy as np
    from rich.table import Table

    table = Table(title=f"{geom.name}: {state.preload_mode} preload, one bearing "
                        "(F_a actual preload, d_a axial displacement from first contact)")
    columns = [("rpm", "speed_rpm", 1, "{:.0f}"), ("dT K", "delta_T_C", 1, "{:.1f}"),
               ("F_a N", "preload_N", 1, "{:.1f}"),
               ("a_i deg", "contact_angle_inner_deg", 1, "{:.3f}"),
               ("a_o deg", "contact_angle_outer_deg", 1, "{:.3f}"),
               ("Q_i N", "contact_load_inner_N", 1, "{:.2f}"), ("Q_o N", "contact_load_outer_N", 1, "{:.2f}"),
               ("d_a um", "axial_displacement_m", 1e6, "{:.3f}"),
               ("k_a N/um", "axial_stiffness_N_per_m", 1e-6, "{:.2f}"),
               ("k_r N/um", "radial_stiffness_N_per_m", 1e-6, "{:.2f}"),
               ("F_c N", "centrifugal_force_N", 1, "{:.3f}"), ("M_g mNm", "gyroscopic_moment_N_m", 1e3, "{:.3f}")]
    for title, _, _, _ in columns:
        table.add_column(title, justify="right")
    table.add_column("ok")
    values = {key: np.ravel(getattr(state, key)) for _, key, _, _ in columns}
    for i, ok in enumerate(np.ravel(state.converged)):
        cells = []
        for _, key, factor, fmt in columns:
            value = values[key][i] * factor
            cells.append(fmt.format(value) if np.isfinite(value) else "-")
        table.add_row(*cells, "yes" if ok else "NO")
    return table


def _plot(state, geom, path: Path, preload_N: float) -> None:
    """The paper's Fig. 5: (a) inner and (b) outer contact angle, (c) inner and (d) outer contact
    load, (e) axial and (f) radial stiffness against the temperature rise, one curve per speed.

    The report draws the same panels: both use :func:`analysis.figures.bearing_model_figure`.
    """
    from analysis.figures import bearing_model_figure

    records = state.to_records()
    figure = bearing_model_figure(records, sorted({r["speed_rpm"] for r in records}))
    figure.suptitle(f"{geom.name}, {state.preload_mode} preload {preload_N:g} N: one bearing")
    try:
        figure.savefig(path, dpi=110)
    except OSError as exc:
        raise ConfigError(f"--plot: cannot write {path} ({exc})")
