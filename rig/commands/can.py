"""``rig serve-can``: the software rig's CAN bus on 127.0.0.1, over the socketcand protocol."""
from __future__ import annotations

import math
import signal
from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command("serve-can")
    def serve_can(
        host: str = typer.Option("127.0.0.1", "--host", help="Address to listen on."),
        port: int = typer.Option(29536, "--port", help="TCP port (socketcand's default); 0 picks "
                                 "a free one and prints it."),
        channel: str = typer.Option("vcan0", "--channel", help="The bus name clients open."),
        rig_path: Path | None = typer.Option(None, "--rig", help="Rig description (TOML); "
                                                "default: the shipped default rig."),
        seed: int = typer.Option(0, "--seed", help="Seed of the rig's random generator."),
        dbc: Path | None = typer.Option(None, "--dbc", help="CAN database; default: the "
                                           "rig's rigsim/rigs/rig.dbc."),
        time_scale: float = typer.Option(1.0, "--time-scale", help="Simulated seconds per wall "
                                         "second (frames still go out at the DBC's rate)."),
        duration: float | None = typer.Option(None, "--duration", help="Stop after this many "
                                                 "seconds (default: until Ctrl-C or SIGTERM)."),
        log: Path | None = typer.Option(None, "--log", help="Write every frame produced, "
                                           "its values and fate, as JSON lines."),
        drop_every: int = typer.Option(0, "--drop-every", help="TEST AID: withhold every N-th "
                                       "frame of each message from the bus."),
        bus_off_at: float | None = typer.Option(None, "--bus-off-at", help="TEST AID: go "
                                                   "bus-off S seconds after the first client "
                                                   "entered raw mode."),
        bus_off_duration: float = typer.Option(0.5, "--bus-off-duration", help="TEST AID: "
                                               "seconds the bus-off lasts."),
    ) -> None:
        """Serve the software rig's slow channels as CAN frames (socketcand protocol).

        Record them with `rig acquire --source can --interface socketcand --channel vcan0
        --bus-option host=127.0.0.1 --bus-option port=29536`.
        """
        from rigsim.errors import DriverError

        faults = fault_injection(drop_every, bus_off_at, bus_off_duration)  # before the rig: cheap
        try:
            from rigsim.rig import Rig
        except ImportError as exc:
            raise DriverError(f"the software rig (rigsim.rig) is not available: {exc}") from None
        rig = Rig.from_file(None if rig_path is None else str(rig_path), seed=seed)
        run_server(rig, host=host, port=port, channel=channel, dbc=dbc, time_scale=time_scale,
                   duration=duration, log=log, faults=faults)


def fault_injection(drop_every: int = 0, bus_off_at: float | None = None,
                    bus_off_duration: float = 0.5):
    """The test aids of ``rig serve-can`` as :class:`rigsim.gateway.Faults` (ConfigError when bad)."""
    from rigsim.gateway import Faults

    return Faults(drop_every=drop_every,
                  bus_off_at_s=math.nan if bus_off_at is None else bus_off_at,
                  bus_off_duration_s=bus_off_duration)


def run_server(provider, *, host: str, port: int, channel: str, dbc: Path | None = None,
               time_scale: float = 1.0, duration: float | None = None, log: Path | None = None,
               faults=None) -> None:
    """Serve ``provider``'s slow channels until ``duration`` ends, Ctrl-C or SIGTERM."""
    from rig.console import console
    from rigsim.gateway import Faults, RigBus, SocketcandServer

    faults = Faults() if faults is None else faults
    rig_bus = RigBus(provider, dbc, time_scale=time_scale)
    stop = {"requested": False}

    def on_signal(signum, frame) -> None:  # end the loop cleanly; sockets closed below
        stop["requested"] = True

    previous = signal.signal(signal.SIGTERM, on_signal)
    with SocketcandServer(rig_bus, host=host, port=port, channel=channel, faults=faults,
                          log_path=log) as server:
        bound_host, bound_port = server.address
        # plain print: tests and scripts read this line to learn the port
        print(f"serving socketcand on {bound_host}:{bound_port} channel {channel} "
              f"({', '.join(rig_bus.periodic_messages)} every {rig_bus.period_s * 1000:.0f} ms)",
              flush=True)
        try:
            server.serve(duration_s=duration, should_stop=lambda: stop["requested"])
        except KeyboardInterrupt:
            pass
        finally:
            signal.signal(signal.SIGTERM, previous)
        console.print(f"stopped: {server.n_frames_sent} frames sent, "
                      f"{server.n_frames_dropped} withheld", highlight=False)
