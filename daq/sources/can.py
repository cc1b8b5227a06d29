"""The ``can`` source: any python-can bus, decoded with cantools from the rig's DBC file.

The bus is configured exactly as python-can configures it: ``interface``, ``channel``,
``bitrate`` and extra options (``bus_options``, e.g. ``host`` and ``port`` for socketcand), and
whatever is not given comes from python-can's own sources -- its config file (``config_file`` or
``~/.canrc``, ``can.ini``) and the environment variables ``CAN_INTERFACE``, ``CAN_CHANNEL``,
``CAN_BITRATE`` and ``CAN_CONFIG`` (resolved by :func:`can.util.load_config`).

What a read delivers (:class:`daq.sources.base.SourceOutput`):

- ``can_frames``: every frame as received, error frames included (SCHEMA 1.7), for
  ``/can/frames``; :attr:`CanSource.dbc_text` is the DBC for that dataset's ``dbc`` attribute;
- ``series``: every signal of the DBC's periodic messages except the rolling counters, decoded
  with :mod:`daq.candecode` (the same values as cantools), named like the DBC signal, with the
  role and location of the signal's ``RigRole`` and ``RigLocation`` attributes;
- ``events``: ``gap`` when a message's rolling counter jumps (value = frames lost), ``bus_error``
  for an error frame, a bus-off or an error state of the bus, and for a silent bus; ``marker`` when
  frames arrive again after an outage.

Lost frames. The counter of a message runs modulo ``2**bits``; the frames lost between two
received frames are ``(c1 - c0 - 1) mod 2**bits`` plus as many whole turns of the counter as the
time between them holds (the message's ``GenMsgCycleTime``). When counter and time disagree beyond
a couple of frames over a long gap, the sender restarted (its counter started again) and the time
says how many frames are missing (:func:`frames_lost`).

Silence. A bus that delivers nothing for ``silence_timeout_s`` (default: ten cycles of the
slowest periodic message, at least 1 s) is taken as a lost link: a ``bus_error`` event, the bus
is shut down and opened again every ``reconnect_interval_s`` until frames come again (then a
``marker`` says how long it was silent). This matters for
socketcand, whose python-can client raises nothing when the server goes away; the source polls
with ``recv(timeout=0)`` and sleeps between polls, so a dead connection costs no CPU.

Times. Frames carry the bus's timestamp (socketcand: the gateway's clock, SocketCAN: the
kernel's). ``clock="auto"`` uses it when it is within 5 s of this computer's clock and otherwise
maps it onto this clock at the first frame; ``"bus"`` and ``"host"`` (time of reception) force
one or the other.
"""
from __future__ import annotations

import math
import socket
import threading
import time
from importlib import resources
from pathlib import Path

import numpy as np

from daq.candecode import CAN_FRAME_DTYPE, MessageDecoder, decode_frames, load_dbc
from daq.sources.base import SERIES, BaseSource, ChannelInfo, SeriesChunk, SourceEvent, SourceOutput
from rigsim.errors import ConfigError, DriverError
from rigsim.tomlfile import read_toml

COUNTER_ROLE = "rolling_counter"
COMMAND_ROLES = ("setpoint_temperature", "speed_command")

#: SocketCAN error classes (linux/can/error.h), as error frames carry them in the identifier.
ERROR_CLASSES = ((0x001, "tx timeout"), (0x002, "lost arbitration"), (0x004, "controller problem"),
                 (0x008, "protocol violation"), (0x010, "transceiver problem"), (0x020, "no ack"),
                 (0x040, "bus-off"), (0x080, "bus error"), (0x100, "controller restarted"))

_POLL_S = 0.005  # sleep between empty polls of the bus
_MAX_FRAMES_PER_READ = 50_000
_NOTE_CHARS = 80  # the events table's note field (SCHEMA 1.6)
_CLOCK_AGREEMENT_S = 5.0


def shipped_dbc_path() -> Path:
    """The rig's CAN database shipped in the rigsim package (a data file, not code)."""
    return Path(str(resources.files("rigsim").joinpath("rigs/rig.dbc")))


def dbc_path_for(rig_path: str | Path | None) -> Path:
    """The DBC named by a rig description's ``[can] dbc`` key (relative to the TOML file), or
    the shipped ``rigsim/rigs/rig.dbc`` when the rig names none."""
    if rig_path is None:
        return shipped_dbc_path()
    rig_path = Path(rig_path)
    description = read_toml(rig_path, "rig file")
    dbc = description.get("can", {}).get("dbc") if isinstance(description.get("can"), dict) else None
    if dbc is None:
        return shipped_dbc_path()
    if not isinstance(dbc, str):
        raise ConfigError(f"{rig_path}: can.dbc = {dbc!r}: give the DBC file's path as a string")
    path = Path(dbc)
    return path if path.is_absolute() else rig_path.parent / path


def _attribute(signal, name: str) -> str:
    attributes = signal.dbc.attributes if signal.dbc is not None else {}
    attribute = attributes.get(name)
    return "" if attribute is None else str(attribute.value)


def error_classes(arbitration_id: int) -> str:
    """The SocketCAN error classes set in an error frame's identifier, in words."""
    names = [name for bit, name in ERROR_CLASSES if arbitration_id & bit]
    return ", ".join(names) if names else f"class 0x{arbitration_id:X}"


def frames_lost(counter_step: int, dt_s: float, cycle_s: float | None, modulus: int, *,
                across_reopen: bool = False) -> tuple[int, str]:
    """Frames lost between two frames of one message, and how it was found.

    ``counter_step`` is ``(c1 - c0 - 1) mod modulus``, ``dt_s`` the time between the frames.

    - Frames closer than three cycles: the counter alone counts (a step of ``modulus - 1`` is
      the same frame twice).
    - Farther apart, whole turns of the counter hidden in ``dt_s`` are added. If the counter then
      claims more frames than the time holds (beyond max(2 frames, 25 %)), the sender restarted
      and its counter started again: the time counts. If it claims fewer, the sender was late
      (a stalled gateway stamps late frames late): the counter counts.
    - Across a reopening of the bus (``across_reopen``) the far end may have restarted without
      the counter saying so: when the two disagree, the time counts.
    """
    if cycle_s is None or not math.isfinite(dt_s) or dt_s < 3 * cycle_s:
        return (0 if counter_step == modulus - 1 else counter_step), ""
    from_time = max(round(dt_s / cycle_s) - 1, 0)
    turns = max(0, round((from_time - counter_step) / modulus))
    from_counter = counter_step + turns * modulus
    tolerance = max(2.0, 0.25 * from_time)
    if abs(from_counter - from_time) <= tolerance:
        return from_counter, ""
    if across_reopen:
        return from_time, "bus reopened; counted from the time gap"
    if from_counter > from_time:
        return from_time, "counter restarted; counted from the time gap"
    return from_counter, ""


class _Tracked:
    """Rolling-counter state of one periodic message."""

    def __init__(self, message, counter_signal) -> None:
        self.name = message.name
        self.counter = counter_signal.name if counter_signal is not None else None
        self.modulus = 1 << counter_signal.length if counter_signal is not None else 0
        self.cycle_s = message.cycle_time / 1000.0 if message.cycle_time else None
        self.last_counter: int | None = None
        self.last_t_s = math.nan
        self.across_reopen = False  # the next frame is the first since the bus was reopened


class CanSource(BaseSource):
    """A python-can bus as a source of ``series`` channels (see the module docstring).

    Parameters
    ----------
    interface, channel, bitrate : as :func:`can.Bus` takes them; None leaves them to python-can's
        config file and environment variables.
    config_file : python-can's config file (default: its usual locations).
    bus_options : extra keyword options of the bus, as strings (``{"host": "127.0.0.1",
        "port": "29536"}``) or values; python-can casts strings as it does for its config file.
    rig_path : rig description whose ``[can] dbc`` key names the DBC; ``dbc`` names it directly.
        Default: the shipped ``rigsim/rigs/rig.dbc``.
    silence_timeout_s, reconnect_interval_s, clock : see the module docstring.
    config_context : section of python-can's config file.
    """

    name = "can"
    paced = True

    def __init__(self, interface: str | None = None, channel: str | None = None,
                 bitrate: int | None = None, *, config_file: str | None = None,
                 bus_options: dict | None = None, rig_path: str | None = None,
                 dbc: str | Path | None = None, silence_timeout_s: float | None = None,
                 reconnect_interval_s: float = 0.25, clock: str = "auto",
                 config_context: str | None = None) -> None:
        if clock not in ("auto", "bus", "host"):
            raise ConfigError(f"clock = {clock!r}: choose 'auto', 'bus' or 'host'")
        self._config = self._resolve_config(interface, channel, bitrate, bus_options or {},
                                            config_file, config_context)
        dbc_path = Path(dbc) if dbc is not None else dbc_path_for(rig_path)
        self.dbc_path = dbc_path
        self.database = load_dbc(dbc_path)
        self.dbc_text: str | None = dbc_path.read_text(encoding="utf-8", errors="replace")
        self._clock = clock
        self._tracked: dict[str, _Tracked] = {}
        self._decoders: dict[str, MessageDecoder] = {}
        self._channels: list[ChannelInfo] = []
        self._series_of: dict[str, list[str]] = {}  # message -> its series signals
        self._commands: dict[str, tuple[object, object]] = {}  # role -> (message, signal)
        self._describe_database()
        cycles = [t.cycle_s for t in self._tracked.values() if t.cycle_s]
        self.silence_timeout_s = (float(silence_timeout_s) if silence_timeout_s is not None
                                  else max(1.0, 10 * max(cycles, default=0.1)))
        if not self.silence_timeout_s > 0 or not reconnect_interval_s > 0:
            raise ConfigError("silence_timeout_s and reconnect_interval_s must be > 0")
        self.reconnect_interval_s = float(reconnect_interval_s)
        self._bus = None
        self._lock = threading.Lock()  # the bus is swapped by read() and used by send_setpoint()
        self._last_rx = 0.0  # monotonic time of the last frame (or of opening the bus)
        self._outage_from: float | None = None  # monotonic time of the last frame before an outage
        self._n_reopened = 0
        self._next_attempt = 0.0
        self._bus_offset_s: float | None = None
        self._bus_state_error = False

    # ---- configuration ------------------------------------------------------------------------
    @staticmethod
    def _resolve_config(interface, channel, bitrate, bus_options, config_file, context) -> dict:
        import can

        given = {key: value for key, value in
                 (("interface", interface), ("channel", channel), ("bitrate", bitrate))
                 if value is not None}
        for key, value in bus_options.items():
            if key in ("interface", "channel", "bitrate") and key in given:
                raise ConfigError(f"bus option {key} given twice (also as --{key})")
            given[key] = value
        try:
            config = dict(can.util.load_config(path=config_file, config=given, context=context))
        except can.CanInterfaceNotImplementedError:
            if given.get("interface") is None:
                raise ConfigError("no CAN interface given: pass --interface, set CAN_INTERFACE "
                                  "or python-can's config file") from None
            raise ConfigError(f"unknown CAN interface {given['interface']!r}: python-can knows "
                              f"{', '.join(sorted(can.VALID_INTERFACES))}") from None
        except (ValueError, TypeError) as exc:  # python-can's checks of port, timing, state
            options = " ".join(f"{k}={v!r}" for k, v in given.items()) or "(none given)"
            raise ConfigError(f"CAN bus configuration {options}: {exc}") from None
        if config.get("interface") is None:
            raise ConfigError("no CAN interface given: pass --interface, set CAN_INTERFACE or "
                              "python-can's config file")
        return config

    def _describe_database(self) -> None:
        for message in self.database.messages:
            roles = {s.name: _attribute(s, "RigRole") for s in message.signals}
            commands = [s for s in message.signals if roles[s.name] in COMMAND_ROLES]
            for signal in commands:
                self._commands[roles[signal.name]] = (message, signal)
            if commands:
                continue  # the rig receives these; they are not measurements
            counter = next((s for s in message.signals if roles[s.name] == COUNTER_ROLE), None)
            self._tracked[message.name] = _Tracked(message, counter)
            self._decoders[message.name] = MessageDecoder(message)
            self._series_of[message.name] = [s.name for s in message.signals if s is not counter]
            for signal in message.signals:
                if signal is counter:
                    continue
                self._channels.append(ChannelInfo(
                    name=signal.name, role=roles[signal.name], unit=signal.unit or "",
                    kind=SERIES, location=_attribute(signal, "RigLocation"),
                    source=f"{message.name}.{signal.name}",
                    range_min=-math.inf if signal.minimum is None else float(signal.minimum),
                    range_max=math.inf if signal.maximum is None else float(signal.maximum),
                    dtype="float64"))

    @property
    def where(self) -> str:
        """The bus in words, for messages: ``socketcand at 127.0.0.1:29536`` or ``pcan PCAN_USBBUS1``."""
        if self._config["interface"] == "socketcand":
            return f"socketcand at {self._config.get('host')}:{self._config.get('port')}"
        return f"{self._config['interface']} {self._config.get('channel')}"

    def channels(self) -> list[ChannelInfo]:
        return list(self._channels)

    def description(self) -> dict:
        described = super().description()
        described["can"] = {"interface": self._config["interface"],
                            "channel": self._config.get("channel"),
                            "bus": self.where, "dbc": self.dbc_path.name}
        return described

    # ---- the bus --------------------------------------------------------------------------------
    def start(self, t0_ns: int) -> None:
        super().start(t0_ns)
        self._bus = self._open()
        self._last_rx = time.monotonic()

    def stop(self) -> None:
        with self._lock:
            bus, self._bus = self._bus, None
        if bus is not None:
            bus.shutdown()

    def _open(self):
        """A new bus object; :class:`DriverError` with one line when it cannot be opened."""
        import can

        if self._config["interface"] == "socketcand":
            self._probe_socketcand()
        try:
            return can.Bus(ignore_config=True, **self._config)
        except (can.CanError, OSError, ValueError, TimeoutError) as exc:
            detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise DriverError(f"cannot open CAN bus {self.where}: {detail}") from None

    def _probe_socketcand(self) -> None:
        """Connect once and read the greeting before python-can does: its client retries a
        refused connection for 10 s at full speed and waits for the greeting forever."""
        host, port = self._config.get("host"), self._config.get("port")
        if host is None or port is None:
            raise ConfigError("socketcand needs host and port: --bus-option host=ADDRESS "
                              "--bus-option port=PORT")
        try:
            with socket.create_connection((host, int(port)), timeout=2.0) as probe:
                greeting = probe.recv(64)
        except ConnectionRefusedError:
            raise DriverError(f"cannot reach socketcand at {host}:{port}: connection refused") from None
        except TimeoutError:
            raise DriverError(f"cannot reach socketcand at {host}:{port}: timed out") from None
        except OSError as exc:
            reason = (exc.strerror or str(exc)).lower()
            raise DriverError(f"cannot reach socketcand at {host}:{port}: {reason}") from None
        if not greeting.startswith(b"< hi >"):
            raise DriverError(f"{host}:{port} is not a socketcand server (it greeted "
                              f"{greeting[:20]!r})")

    # ---- reading ------------------------------------------------------------------------------
    def read(self, timeout_s: float = 0.1) -> SourceOutput:
        out = SourceOutput()
        deadline = time.monotonic() + max(timeout_s, 0.0)
        if self._bus is None:
            self._reconnect(out)
        if self._bus is None:
            time.sleep(max(0.0, min(deadline, self._next_attempt) - time.monotonic()))
            return out
        messages = self._drain(deadline, out)
        self._check_bus_state(out)
        if messages:
            self._last_rx = time.monotonic()
            if self._outage_from is not None:
                self._end_outage(out)
            self._process(messages, out)
        elif self._bus is not None and time.monotonic() - self._last_rx > self.silence_timeout_s:
            self._lose_link(out, f"no frames for {self.silence_timeout_s:g} s")
        return out

    def _drain(self, deadline: float, out: SourceOutput) -> list[tuple]:
        """``(message, host_time_ns)`` of the frames waiting on the bus; waits (sleeping, not
        spinning) until one comes or the deadline passes, then takes everything already there."""
        import can

        messages = []
        bus = self._bus
        while len(messages) < _MAX_FRAMES_PER_READ:
            try:
                message = bus.recv(timeout=0)
            except (can.CanError, OSError) as exc:
                detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                self._lose_link(out, f"receive failed: {detail}")
                break
            if message is not None:
                messages.append((message, time.time_ns()))
                continue
            now = time.monotonic()
            if messages or now >= deadline or now - self._last_rx > self.silence_timeout_s:
                break
            time.sleep(min(_POLL_S, deadline - now))
        return messages

    def _lose_link(self, out: SourceOutput, why: str) -> None:
        """Shut the bus down to open it again; the first loss of an outage is a ``bus_error``
        (further silent reopenings of the same outage are not, so a dead bus does not flood
        the events table)."""
        with self._lock:
            bus, self._bus = self._bus, None
        if bus is not None:
            try:
                bus.shutdown()
            except Exception:  # noqa: BLE001 - a half-dead bus may fail to close; it is gone
                pass
        self._next_attempt = time.monotonic()
        if self._outage_from is None:
            self._outage_from = self._last_rx
            self._n_reopened = 0
            out.events.append(SourceEvent(t_s=self.now_s(), kind="bus_error",
                                          channel=str(self._config.get("channel") or "")[:32],
                                          note=f"{why}; reconnecting"[:_NOTE_CHARS]))

    def _reconnect(self, out: SourceOutput) -> None:
        now = time.monotonic()
        if now < self._next_attempt:
            return
        self._next_attempt = now + self.reconnect_interval_s
        try:
            bus = self._open()
        except (DriverError, ConfigError):
            return  # still unreachable: try again later
        with self._lock:
            self._bus = bus
        self._n_reopened += 1
        self._last_rx = time.monotonic()  # the silence clock starts again with the new bus
        self._bus_offset_s = None  # a reopened device may have restarted its clock
        for tracked in self._tracked.values():
            tracked.across_reopen = True

    def _end_outage(self, out: SourceOutput) -> None:
        silent_s = time.monotonic() - self._outage_from
        out.events.append(SourceEvent(
            t_s=self.now_s(), kind="marker", channel=str(self._config.get("channel") or "")[:32],
            note=f"frames again after {silent_s:.1f} s; bus reopened {self._n_reopened}x"
            [:_NOTE_CHARS]))
        self._outage_from = None

    def _check_bus_state(self, out: SourceOutput) -> None:
        """Interfaces that report the controller state (PCAN, Kvaser, ...): ERROR is bus-off
        or error passive. socketcand reports it with error frames instead."""
        import can

        bus = self._bus
        try:
            in_error = bus is not None and bus.state == can.BusState.ERROR
        except (can.CanError, OSError, NotImplementedError):
            return
        if in_error and not self._bus_state_error:
            out.events.append(SourceEvent(t_s=self.now_s(), kind="bus_error",
                                          channel=str(self._config.get("channel") or "")[:32],
                                          note="bus state ERROR (bus-off or error passive)"))
        self._bus_state_error = in_error

    def _session_time(self, message, host_time_ns: int) -> float:
        host_s = host_time_ns / 1e9
        if self._clock == "host":
            return host_s - self._t0_ns / 1e9
        if self._bus_offset_s is None:
            agree = abs(message.timestamp - host_s) < _CLOCK_AGREEMENT_S
            self._bus_offset_s = 0.0 if (agree or self._clock == "bus") else host_s - message.timestamp
        return message.timestamp + self._bus_offset_s - self._t0_ns / 1e9

    def _process(self, messages: list, out: SourceOutput) -> None:
        frames = np.zeros(len(messages), CAN_FRAME_DTYPE)
        frames["t_s"] = [self._session_time(m, host_ns) for m, host_ns in messages]
        frames["arbitration_id"] = [m.arbitration_id for m, _ in messages]
        frames["is_extended"] = [m.is_extended_id for m, _ in messages]
        frames["is_fd"] = [m.is_fd for m, _ in messages]
        frames["is_error"] = [m.is_error_frame for m, _ in messages]
        for row, (message, _) in enumerate(messages):
            data = bytes(message.data)[:64]
            frames["dlc"][row] = len(data)
            frames["data"][row, :len(data)] = np.frombuffer(data, dtype=np.uint8)
        out.can_frames = frames
        for i in np.flatnonzero(frames["is_error"]):
            ident = int(frames["arbitration_id"][i])
            out.events.append(SourceEvent(t_s=float(frames["t_s"][i]), kind="bus_error",
                                          channel=str(self._config.get("channel") or "")[:32],
                                          value=float(ident),
                                          note=f"error frame: {error_classes(ident)}"[:_NOTE_CHARS]))
        decoded = decode_frames(frames, self.database, messages=list(self._tracked),
                                decoders=self._decoders)
        for name, message in decoded.items():
            tracked = self._tracked[name]
            if tracked.counter is not None:
                self._count_gaps(tracked, message.t_s, message.signals[tracked.counter], out)
            for signal in self._series_of[name]:
                values = message.signals[signal]
                t_s = message.t_s
                if signal in message.present:  # multiplexed: only where selected
                    keep = message.present[signal]
                    values, t_s = values[keep], t_s[keep]
                if len(values):
                    out.series.append(SeriesChunk(channel=signal, t_s=t_s.copy(), value=values))
            if message.n_short:
                out.events.append(SourceEvent(
                    t_s=float(message.t_s[-1]) if len(message.t_s) else self.now_s(),
                    kind="bus_error", channel=name[:32], value=float(message.n_short),
                    note=f"{message.n_short} frames shorter than the DBC's {name}: not decoded"
                    [:_NOTE_CHARS]))

    def _count_gaps(self, tracked: _Tracked, t_s: np.ndarray, counter_values: np.ndarray,
                    out: SourceOutput) -> None:
        counters = counter_values.astype(np.int64)
        first_across_reopen = tracked.across_reopen and tracked.last_counter is not None
        if tracked.last_counter is None:
            previous_c = counters[:-1]
            previous_t = t_s[:-1]
            current_c, current_t = counters[1:], t_s[1:]
        else:
            previous_c = np.concatenate([[tracked.last_counter], counters[:-1]])
            previous_t = np.concatenate([[tracked.last_t_s], t_s[:-1]])
            current_c, current_t = counters, t_s
        step = (current_c - previous_c - 1) % tracked.modulus
        dt = current_t - previous_t
        time_trusted = self._clock != "host" and tracked.cycle_s is not None
        suspicious = step != 0
        if time_trusted:  # a whole turn of the counter leaves it looking right
            suspicious |= dt > (tracked.modulus - 0.5) * tracked.cycle_s
        for i in np.flatnonzero(suspicious):
            lost, how = frames_lost(int(step[i]), float(dt[i]),
                                    tracked.cycle_s if time_trusted else None, tracked.modulus,
                                    across_reopen=first_across_reopen and i == 0)
            if lost <= 0:
                continue
            note = how or f"counter {previous_c[i]} -> {current_c[i]}"
            out.events.append(SourceEvent(t_s=float(current_t[i]), kind="gap",
                                          channel=tracked.name[:32], value=float(lost),
                                          note=f"{lost} frames lost ({note})"[:_NOTE_CHARS]))
        tracked.last_counter = int(counters[-1])
        tracked.last_t_s = float(t_s[-1])
        tracked.across_reopen = False

    # ---- commands -----------------------------------------------------------------------------
    def send_setpoint(self, *, temperature_C: float | None = None,
                      speed_rpm: float | None = None) -> bool:
        """Send the heater setpoint and/or spindle speed as the DBC's command frames.

        True when every requested value went out as a frame; False when the DBC has no such
        command or the bus is down (the operator must set it). A value outside the DBC range is
        a :class:`ConfigError`.
        """
        import can
        from cantools.database.errors import EncodeError

        requested = [(role, value) for role, value in
                     (("setpoint_temperature", temperature_C), ("speed_command", speed_rpm))
                     if value is not None]
        if not requested:
            return False
        accepted = True
        for role, value in requested:
            if role not in self._commands:
                accepted = False
                continue
            message, signal = self._commands[role]
            values = {s.name: (value if s is signal else (s.initial or 0)) for s in message.signals}
            try:
                data = message.encode(values, scaling=True, strict=True)
            except EncodeError as exc:  # out of the DBC's range
                raise ConfigError(f"{message.name}.{signal.name} = {value}: {exc}") from None
            frame = can.Message(arbitration_id=message.frame_id, data=data,
                                is_extended_id=bool(message.is_extended_frame))
            with self._lock:
                if self._bus is None:
                    accepted = False
                    continue
                try:
                    self._bus.send(frame)
                except (can.CanError, OSError):
                    accepted = False
        return accepted
