"""``rig acquire`` (record a session from a source) and ``rig import`` (TDMS/CSV -> session)."""
from __future__ import annotations

import math
import signal
import sys
import time
from pathlib import Path

import typer

from rig.console import err_console, progress_callback

SOURCES = ("sim", "can", "nidaqmx", "replay")


def register(app: typer.Typer) -> None:
    @app.command("acquire")
    def acquire(
        out: Path = typer.Option(..., "--out", help="The session file to write (HDF5)."),
        plan: str | None = typer.Option(None, "--plan", help="Campaign plan (TOML), or a "
                                        "shipped one: paper, paper-fine, quick. Default with "
                                        "--source sim: paper; with replay: the session's own."),
        duration: float | None = typer.Option(None, "--duration", help="Record every channel "
                                              "freely for S seconds as one soak run, no plan."),
        rig_path: Path | None = typer.Option(None, "--rig", help="Rig description (TOML); "
                                             "default: the shipped default rig."),
        source: list[str] = typer.Option(["sim"], "--source", help="sim, can, nidaqmx or "
                                         "replay; repeat it to record from several at once "
                                         "(e.g. nidaqmx for the fast channels, can for the "
                                         "slow ones and the setpoints)."),
        seed: int = typer.Option(0, "--seed", help="Seed of the software rig (--source sim)."),
        realtime: bool = typer.Option(False, "--realtime", help="Pace the simulator or the "
                                      "replay to the wall clock (default: as fast as possible)."),
        overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing --out."),
        interface: str | None = typer.Option(None, "--interface", help="CAN: python-can "
                                             "interface (or CAN_INTERFACE / its config file)."),
        channel: str | None = typer.Option(None, "--channel", help="CAN: channel (or "
                                           "CAN_CHANNEL)."),
        bitrate: int | None = typer.Option(None, "--bitrate", help="CAN: bit rate (or "
                                           "CAN_BITRATE)."),
        bus_option: list[str] = typer.Option([], "--bus-option", help="CAN: extra bus option "
                                             "KEY=VALUE (e.g. host=127.0.0.1, port=29536); "
                                             "repeatable."),
        can_config: Path | None = typer.Option(None, "--can-config", help="CAN: python-can's "
                                               "config file (or CAN_CONFIG)."),
        ni_config: Path | None = typer.Option(None, "--ni-config", help="nidaqmx: the DAQ "
                                              "configuration (TOML, see docs/acquisition.md)."),
        replay_file: Path | None = typer.Option(None, "--file", help="replay: the session to "
                                                "play back."),
        min_free_mb: float = typer.Option(200.0, "--min-free-mb", help="Stop cleanly when less "
                                          "than this is free on the output's disk."),
        queue_items: int = typer.Option(64, "--queue-items", help="Reads each source's queue "
                                        "holds before blocks are dropped (and recorded as gaps)."),
        quiet: bool = typer.Option(False, "--quiet", help="No progress display."),
        test_writer_delay: float = typer.Option(0.0, "--test-writer-delay", hidden=True,
                                                help="TEST AID: seconds the writer thread "
                                                "sleeps before each write."),
    ) -> int:
        """Record a session: a campaign plan (setpoints, soaks, impact and vibration runs) or a
        free recording, from the software rig or real hardware, into one HDF5 session file."""
        from daq.plan import load_plan
        from daq.recorder import Recorder
        from daq.sources import open_source
        from rigsim.errors import ConfigError

        names = list(dict.fromkeys(source))  # in order, once each
        for name in names:
            if name not in SOURCES:
                raise ConfigError(f"--source {name!r}: choose one of {', '.join(SOURCES)}")
        if plan is not None and duration is not None:
            raise ConfigError("give --plan or --duration, not both")
        if duration is not None and not (math.isfinite(duration) and duration > 0):
            raise ConfigError(f"--duration {duration:g}: must be a positive number of seconds")
        if out.exists() and not overwrite:
            raise ConfigError(f"{out}: exists already; refusing to overwrite it "
                              "(give --overwrite)")
        the_plan = load_plan(plan) if plan is not None else None
        configs = _source_configs(names, rig_path=rig_path, seed=seed, realtime=realtime,
                                  interface=interface, channel=channel, bitrate=bitrate,
                                  bus_option=bus_option, can_config=can_config,
                                  ni_config=ni_config, replay_file=replay_file)
        sources = [open_source(name, **configs[name]) for name in names]
        if the_plan is None and duration is None:
            if "sim" in names:
                the_plan = load_plan("paper")
            elif names == ["replay"]:
                the_plan = sources[0].recorded_plan()
                if the_plan is None:
                    duration = sources[0].recorded_duration_s()
            else:
                raise ConfigError(f"--source {' --source '.join(names)} needs --plan PLAN.toml "
                                  "or --duration S")
        display = _Display(quiet)
        if queue_items < 1:
            raise ConfigError(f"--queue-items {queue_items}: must be at least 1")
        hook = (lambda: time.sleep(test_writer_delay)) if test_writer_delay > 0 else None
        recorder = Recorder(sources, out, overwrite=overwrite, queue_items=queue_items,
                            min_free_bytes=min_free_mb * 1e6, live=display.live,
                            prompt=display.prompt, progress=display.progress, writer_hook=hook)
        recorder.check_ready()  # before the display: a refusal is one line
        with _stop_on_signals(recorder), display.running(out):
            if the_plan is not None:
                summary = recorder.record_plan(the_plan)
            else:
                summary = recorder.record_free(duration)
        return _report(summary)

    @app.command("import")
    def import_(
        file: Path = typer.Argument(..., help="The recording: .tdms (LabVIEW) or .csv."),
        out: Path = typer.Option(..., "--out", help="The session file to write (HDF5)."),
        map_path: Path | None = typer.Option(None, "--map", help="Channel map (TOML): each "
                                             "channel's role, unit, sensitivity and run."),
        overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing --out."),
    ) -> int:
        """Turn a TDMS or CSV recording into a session file, with the map naming each channel's
        role, unit and sensitivity and how the data group into runs."""
        from daq.importers import import_file

        result = import_file(file, out, map_path=map_path, overwrite=overwrite)
        for warning in result.warnings:
            typer.echo(f"warning: {warning}", err=True)
        typer.echo(f"{out}: {len(result.run_ids)} run(s), {result.samples} samples from {file}")
        return 0


_OWN_OPTIONS = {"sim": ("--rig",), "can": ("--interface", "--channel", "--bitrate", "--bus-option",
                                           "--can-config", "--rig"),
                "nidaqmx": ("--ni-config",), "replay": ("--file",)}


def _source_configs(names: list[str], *, rig_path, seed, realtime, interface, channel, bitrate,
                    bus_option, can_config, ni_config, replay_file) -> dict[str, dict]:
    """The keyword configuration of each chosen source; an option none of them takes is refused."""
    from rigsim.errors import ConfigError

    given = {"--interface": interface, "--channel": channel, "--bitrate": bitrate,
             "--bus-option": bus_option or None, "--can-config": can_config,
             "--ni-config": ni_config, "--file": replay_file, "--rig": rig_path}
    taken = {option for name in names for option in _OWN_OPTIONS[name]}
    stray = [key for key, value in given.items() if value is not None and key not in taken]
    if stray:
        raise ConfigError(f"{', '.join(stray)} does not apply to --source "
                          f"{' --source '.join(names)}")
    rig = None if rig_path is None else str(rig_path)
    configs = {}
    for name in names:
        if name == "sim":
            configs[name] = {"rig_path": rig, "seed": seed, "realtime": realtime}
        elif name == "can":
            options = {}
            for item in bus_option or ():
                key, sep, value = item.partition("=")
                if not sep or not key.strip():
                    raise ConfigError(f"--bus-option {item!r}: expected KEY=VALUE")
                options[key.strip()] = value.strip()
            configs[name] = {"interface": interface, "channel": channel, "bitrate": bitrate,
                             "config_file": None if can_config is None else str(can_config),
                             "bus_options": options, "rig_path": rig}
        elif name == "nidaqmx":
            if ni_config is None:
                raise ConfigError("--source nidaqmx needs --ni-config DAQ.toml")
            configs[name] = {"config_path": str(ni_config)}
        else:
            if replay_file is None:
                raise ConfigError("--source replay needs --file SESSION.h5")
            configs[name] = {"path": str(replay_file), "realtime": realtime}
    return configs


class _Display:
    """The recorder's live view: a progress bar per session, levels, temperatures and hits."""

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self._progress = None
        self._context = None
        self._title = "recording"
        self._fraction = 0.0
        self._message = ""
        self._status = None

    def running(self, out: Path):
        """The display's lifetime; the bar itself appears with the first progress, once the
        session is recording (a refusal at the start stays one line)."""
        self._title = f"recording {out.name}"
        return self

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self._context is not None:
            context, self._context, self._progress = self._context, None, None
            context.__exit__(*exc)
        return False

    def progress(self, fraction: float, message: str) -> None:
        self._fraction, self._message = fraction, message
        if self._progress is None and not self.quiet:
            self._context = progress_callback(self._title)
            self._progress = self._context.__enter__()
        self._draw()

    def live(self, status) -> None:
        self._status = status
        if not self.quiet:
            for hit in status.new_hits:
                err_console.print(f"  hit {hit.number + 1}: {hit.peak_N:8.1f} N  {hit.verdict}",
                                  markup=False, highlight=False)
            if status.new_hits:
                self._draw()

    def prompt(self, message: str, wait: bool) -> None:
        from rigsim.errors import ConfigError

        err_console.print(f">>> {message}", markup=False, highlight=False)
        if wait and sys.stdin.readline() == "":
            raise ConfigError(f"nobody at the prompt (stdin is closed) to {message!r}")

    def _draw(self) -> None:
        if self._progress is None:
            return
        text = self._message
        s = self._status
        if s is not None:
            if not math.isnan(s.bearing_temperature_C):
                text += f" | bearing {s.bearing_temperature_C:.2f} C"
            levels = ", ".join(f"{name} {rms:.3g} {s.units.get(name, '')}"
                               for name, (rms, _peak) in list(s.levels.items())[:4])
            if levels and s.run_kind in ("impact", "vibration"):
                text += f" | rms {levels}"
            if s.samples_lost:
                text += f" | LOST {s.samples_lost} samples in {s.n_gaps} gaps"
        self._progress(self._fraction, text)


class _stop_on_signals:
    """SIGINT and SIGTERM end the session cleanly with exit status "abort".

    The first signal asks the recorder to stop and interrupts whatever the main thread waits for
    (a prompt included); later ones are ignored while the file is being closed.
    """

    def __init__(self, recorder):
        self.recorder = recorder
        self.previous = {}

    def _handler(self, signum, frame) -> None:
        name = signal.Signals(signum).name
        for sig in self.previous:
            signal.signal(sig, signal.SIG_IGN)
        self.recorder.stop("abort", f"interrupted by {name}")
        if not self.recorder.closing:
            raise KeyboardInterrupt

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            self.previous[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc):
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)
        return False


def _report(summary) -> int:
    from rigsim.errors import RigError

    if summary.exit_status == "fail":
        if "everything committed is readable" in summary.reason:  # the store said it already
            raise RigError(summary.reason)
        raise RigError(f"{summary.reason} ({summary.path} closed with exit status 'fail'; "
                       "everything committed is readable)")
    line = (f"{summary.path}: {len(summary.run_ids)} run(s), {summary.samples_written} samples, "
            f"{summary.n_hits} hits, {summary.n_gaps} gaps ({summary.samples_lost} samples lost), "
            f"queue peak {summary.max_queue_depth}/{summary.queue_items}, "
            f"exit status {summary.exit_status}")
    if summary.exit_status == "abort":
        typer.echo(f"aborted: {summary.reason}", err=True)
        typer.echo(line, err=True)
        return 130
    typer.echo(line)
    return 0
