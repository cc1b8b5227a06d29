"""The simulated rig's CAN bus, served on TCP with the socketcand protocol.

The software rig's slow channels (bearing temperatures, ambient temperature, spindle speed, heater
power) leave it as the periodic CAN messages of the rig's DBC file (``rigs/rig.dbc``), encoded with
cantools, each with its rolling counter. :class:`SocketcandServer` serves them on 127.0.0.1 the
way a socketcand gateway serves a real bus, so python-can's own ``socketcand`` client records
them; the setpoint frames a client sends (heater setpoint, spindle speed command) are decoded and
handed to the rig.

The protocol as python-can 4.6 speaks it (``can/interfaces/socketcand/socketcand.py``):

- on connect the server sends ``< hi >``; the client sends ``< open CHANNEL >`` and then
  ``< rawmode >``; each is answered ``< ok >`` in a send of its own, because the client compares
  a single ``recv`` with the expected text;
- frames go out as ``< frame ID SEC.USEC HEXDATA >`` (3 hex digits for a standard identifier, 8
  for an extended one, the data as one hex token) and error frames as ``< error CLASS SEC.USEC >``
  with the SocketCAN error class (``CAN_ERR_BUSOFF`` = 0x40, ...);
- the client sends frames as ``< send ID LEN B0 B1 ... >``.

The first frame goes out :data:`RAWMODE_SETTLE_S` after the rawmode ``< ok >``: sent at once it
arrives in the same ``recv`` as the ``< ok >`` and the client's handshake fails.

Which DBC signal carries which rig channel is data, not code: the DBC gives each signal the
attributes ``RigRole`` (SCHEMA roles, ``rolling_counter``, ``setpoint_temperature``,
``speed_command``) and ``RigLocation``, matched against the rig's slow-channel ``role`` and
``location``.

Fault injection (:class:`Faults`) exists for the reliability tests: frames withheld from the bus
("dropped", their counters still advance) and a bus-off episode. A JSON-lines log records every
frame the rig produced with its fate, so a test can compare what a client received with what was
sent.
"""
from __future__ import annotations

import json
import math
import selectors
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from rigsim.errors import BadFileError, ConfigError, DriverError, RigError

#: SocketCAN error classes (linux/can/error.h) used in ``< error CLASS ... >``.
CAN_ERR_BUSOFF = 0x40
CAN_ERR_RESTARTED = 0x100

#: Wait after the rawmode ``< ok >`` before the first frame (python-can needs >= 20 ms).
RAWMODE_SETTLE_S = 0.05

#: A client whose unsent output grows beyond this is too slow to serve and is dropped.
MAX_CLIENT_BACKLOG_BYTES = 4 << 20

COUNTER_ROLE = "rolling_counter"
COMMAND_ROLES = ("setpoint_temperature", "speed_command")


def default_dbc_path() -> Path:
    """The rig's CAN database shipped with rigsim."""
    return Path(str(resources.files("rigsim").joinpath("rigs/rig.dbc")))


def signal_attribute(signal, name: str) -> str:
    """A DBC signal attribute (``RigRole``, ``RigLocation``) as a string, "" when absent."""
    attributes = signal.dbc.attributes if signal.dbc is not None else {}
    attribute = attributes.get(name)
    return "" if attribute is None else str(attribute.value)


class SlowChannelProvider(Protocol):
    """What the gateway needs from a rig: :class:`rigsim.rig.Rig` is one.

    ``advance(duration_s)`` runs the rig for that much simulated time and returns its slow
    channels as ``{name: (t_s, value)}``; ``slow_channels`` describes them (``name``, ``role``,
    ``location``). ``set_setpoint(temperature_C)`` and ``set_speed(speed_rpm)`` are optional.
    A bare callable ``advance`` is accepted too, its channel names being the DBC signal names.
    """

    def advance(self, duration_s: float) -> dict[str, tuple[np.ndarray, np.ndarray]]: ...


@dataclass(frozen=True)
class Faults:
    """Faults injected on the simulated bus (test aids).

    ``drop_every``: every N-th frame of each periodic message never reaches the bus (its
    rolling counter advances all the same), 0 for none. ``bus_off_at_s``: seconds after the
    first client entered raw mode, the gateway's controller goes bus-off for
    ``bus_off_duration_s``: an error frame ``CAN_ERR_BUSOFF``, no frames while off, then
    ``CAN_ERR_RESTARTED``.
    """

    drop_every: int = 0
    bus_off_at_s: float = math.nan
    bus_off_duration_s: float = 0.5

    def __post_init__(self) -> None:
        if self.drop_every < 0 or self.drop_every == 1:
            raise ConfigError(f"drop_every = {self.drop_every}: give 0 (no drops) or N >= 2 "
                              f"(every N-th frame of each message is dropped)")
        if not self.bus_off_duration_s > 0:
            raise ConfigError(f"bus_off_duration_s = {self.bus_off_duration_s}: must be > 0")


@dataclass
class Frame:
    """One periodic frame the rig put on the bus (or tried to)."""

    name: str
    frame_id: int
    is_extended: bool
    data: bytes
    counter: int | None
    signals: dict[str, float]  # the values the frame carries (quantised by the DBC scaling)
    values: dict[str, float]  # the rig's values before encoding
    status: str = "sent"  # "sent", "dropped" (fault injection) or "bus_off"


@dataclass
class _Periodic:
    message: Any  # cantools Message
    channels: dict[str, str]  # DBC signal name -> provider channel name
    counter: str | None  # the rolling-counter signal
    n_generated: int = 0


class RigBus:
    """The rig's side of the bus: periodic messages from the slow channels, commands in.

    ``RigBus(provider, dbc_path=None, time_scale=1.0)``; each :meth:`tick` advances the
    provider by one message period times ``time_scale`` of simulated time and returns the frames
    of that period.
    """

    def __init__(self, provider: SlowChannelProvider | Callable, dbc_path: str | Path | None = None,
                 *, time_scale: float = 1.0) -> None:
        import cantools  # the one heavy import of rigsim, used here only

        if not (time_scale > 0 and math.isfinite(time_scale)):
            raise ConfigError(f"time_scale = {time_scale}: must be a positive number")
        path = Path(dbc_path) if dbc_path is not None else default_dbc_path()
        try:
            self.dbc_text = path.read_text(encoding="utf-8")
            self.database = cantools.database.load_string(self.dbc_text, database_format="dbc")
        except OSError as exc:
            raise BadFileError(f"cannot read CAN database {path}: {exc.strerror or exc}") from None
        except Exception as exc:  # noqa: BLE001 - cantools' parsers raise many error types
            raise BadFileError(f"{path} is not a valid DBC database: {exc}") from None
        self.dbc_path = path
        self.provider = provider
        self.time_scale = float(time_scale)
        self._advance = provider.advance if hasattr(provider, "advance") else provider
        self._periodic = self._map_channels(getattr(provider, "slow_channels", None))
        if not self._periodic:
            raise ConfigError(f"{path}: no periodic message (GenMsgCycleTime) carries rig channels")
        cycle_times = {m.message.cycle_time for m in self._periodic}
        if len(cycle_times) != 1:
            raise ConfigError(f"{path}: the periodic messages have different cycle times "
                              f"{sorted(cycle_times)} ms; the gateway sends them all at one rate")
        self.period_s = cycle_times.pop() / 1000.0
        self._latest: dict[str, float] = {}

    def _map_channels(self, specs) -> list[_Periodic]:
        periodic = []
        for message in self.database.messages:
            roles = {s.name: signal_attribute(s, "RigRole") for s in message.signals}
            if not message.cycle_time or any(r in COMMAND_ROLES for r in roles.values()):
                continue
            counter = next((n for n, r in roles.items() if r == COUNTER_ROLE), None)
            channels = {s.name: self._channel_for(s, specs) for s in message.signals
                        if s.name != counter}
            periodic.append(_Periodic(message, channels, counter))
        return periodic

    def _channel_for(self, signal, specs) -> str:
        """The provider channel a DBC signal carries: same role (and location when the DBC
        names one); without channel descriptions, the channel named like the signal."""
        if specs is None:
            return signal.name
        role = signal_attribute(signal, "RigRole")
        location = signal_attribute(signal, "RigLocation")
        matches = [s.name for s in specs if s.role == role
                   and (not location or getattr(s, "location", "") == location)]
        if len(matches) != 1:
            found = "no" if not matches else f"{len(matches)} ({', '.join(matches)})"
            raise ConfigError(f"{self.dbc_path}: signal {signal.name} (RigRole {role!r}, "
                              f"RigLocation {location!r}) matches {found} slow channels of the rig")
        return matches[0]

    @property
    def periodic_messages(self) -> list[str]:
        return [p.message.name for p in self._periodic]

    def tick(self) -> list[Frame]:
        """Advance the rig by one period and encode the period's frames."""
        result = self._advance(self.period_s * self.time_scale)
        for name, (_, value) in result.items():
            value = np.asarray(value, dtype=float)
            if value.size:
                self._latest[name] = float(value[-1])
        frames = []
        for periodic in self._periodic:
            if not all(ch in self._latest for ch in periodic.channels.values()):
                continue  # the rig has not produced every value of this message yet
            frames.append(self._encode(periodic))
        return frames

    def _encode(self, periodic: _Periodic) -> Frame:
        message = periodic.message
        values = {sig: self._latest[ch] for sig, ch in periodic.channels.items()}
        raw_input: dict[str, float] = {}
        for signal in message.signals:
            if signal.name == periodic.counter:
                raw_input[signal.name] = periodic.n_generated % (1 << signal.length)
                continue
            value = values[signal.name]
            low = signal.minimum if signal.minimum is not None else -math.inf
            high = signal.maximum if signal.maximum is not None else math.inf
            raw_input[signal.name] = min(max(value, low), high)  # a sensor saturates
        data = message.encode(raw_input, scaling=True, strict=False)
        decoded = message.decode(data, decode_choices=False)
        counter = int(decoded[periodic.counter]) if periodic.counter else None
        periodic.n_generated += 1
        return Frame(name=message.name, frame_id=message.frame_id,
                     is_extended=bool(message.is_extended_frame), data=bytes(data),
                     counter=counter,
                     signals={k: float(v) for k, v in decoded.items() if k != periodic.counter},
                     values=values)

    def n_generated(self, name: str) -> int:
        return next(p.n_generated for p in self._periodic if p.message.name == name)

    def apply_command(self, frame_id: int, is_extended: bool, data: bytes) -> dict[str, float] | None:
        """Decode a frame a client sent; a heater setpoint or speed command goes to the rig.

        Returns the decoded signals, or None for a frame that is not a command of the DBC or a
        value the rig refused.
        """
        try:
            message = self.database.get_message_by_frame_id(frame_id)
        except KeyError:
            return None
        roles = {s.name: signal_attribute(s, "RigRole") for s in message.signals}
        if bool(message.is_extended_frame) != bool(is_extended) or not any(
                role in COMMAND_ROLES for role in roles.values()):
            return None
        try:
            decoded = message.decode(data, decode_choices=False)
        except Exception:  # noqa: BLE001 - a malformed command frame is ignored, as a node would
            return None
        for name, role in roles.items():
            try:
                if role == "setpoint_temperature" and hasattr(self.provider, "set_setpoint"):
                    self.provider.set_setpoint(float(decoded[name]))
                elif role == "speed_command" and hasattr(self.provider, "set_speed"):
                    self.provider.set_speed(float(decoded[name]))
            except RigError:  # the rig refuses the value; a bus node keeps running
                return None
        return {k: float(v) for k, v in decoded.items()}


def socketcand_time(t_s: float) -> str:
    """``SEC.USEC`` as socketcand writes timestamps."""
    sec, usec = divmod(round(t_s * 1e6), 1_000_000)
    return f"{sec}.{usec:06d}"


def frame_text(frame_id: int, is_extended: bool, data: bytes, t_s: float) -> str:
    ident = f"{frame_id:08X}" if is_extended else f"{frame_id:03X}"
    return f"< frame {ident} {socketcand_time(t_s)} {data.hex().upper()} >"


def error_text(error_class: int, t_s: float) -> str:
    return f"< error {error_class:08X} {socketcand_time(t_s)} >"


@dataclass
class _Client:
    sock: socket.socket
    peer: str
    state: str = "greeted"  # greeted -> opened -> raw
    inbox: str = ""
    outbox: bytearray = field(default_factory=bytearray)
    frames_from: float = math.inf  # wall time from which frames may be sent


class SocketcandServer:
    """A socketcand server for one simulated bus.

    ``SocketcandServer(rig_bus, host="127.0.0.1", port=29536, channel="vcan0", faults=Faults(),
    log_path=None)`` binds at once (``port=0`` picks a free port: see :attr:`address`);
    :meth:`serve` runs until its duration ends or ``should_stop()`` is true, then
    :meth:`close` (also a context manager).
    """

    def __init__(self, rig_bus: RigBus, *, host: str = "127.0.0.1", port: int = 29536,
                 channel: str = "vcan0", faults: Faults = Faults(),
                 log_path: str | Path | None = None, clock: Callable[[], float] = time.time) -> None:
        self.rig_bus = rig_bus
        self.channel = channel
        self.faults = faults
        self._clock = clock
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listener.bind((host, port))
        except OSError as exc:
            self._listener.close()
            raise DriverError(f"cannot serve socketcand on {host}:{port}: "
                              f"{(exc.strerror or str(exc)).lower()}") from None
        self._listener.listen(8)
        self._listener.setblocking(False)
        self.address: tuple[str, int] = self._listener.getsockname()[:2]
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._listener, selectors.EVENT_READ, None)
        self._clients: dict[int, _Client] = {}
        self._log = open(log_path, "w", encoding="utf-8") if log_path else None
        self._first_raw_at = math.nan
        self._bus_off_until = math.nan
        self._bus_off_done = False
        self.n_frames_sent = 0
        self.n_frames_dropped = 0

    # ---- the main loop --------------------------------------------------------------------
    def serve(self, duration_s: float | None = None,
              should_stop: Callable[[], bool] = lambda: False) -> None:
        """Serve clients and put the rig's frames on the bus every period."""
        start = self._clock()
        end = math.inf if duration_s is None else start + duration_s
        next_tick = start
        self._write_log({"kind": "start", "t": socketcand_time(start),
                         "address": f"{self.address[0]}:{self.address[1]}",
                         "period_s": self.rig_bus.period_s, "drop_every": self.faults.drop_every,
                         "bus_off_at_s": None if math.isnan(self.faults.bus_off_at_s)
                         else self.faults.bus_off_at_s})
        while not should_stop():
            now = self._clock()
            if now >= end:
                break
            if now >= next_tick:
                self._tick(now)
                next_tick += self.rig_bus.period_s
                if next_tick < now:  # fell far behind (a stalled machine): do not burst
                    next_tick = now + self.rig_bus.period_s
            timeout = max(0.0, min(next_tick, end) - self._clock())
            for key, mask in self._selector.select(timeout=min(timeout, 0.05)):
                if key.data is None:
                    self._accept()
                else:
                    self._service(key.data, mask)
        self._write_log({"kind": "stop", "t": socketcand_time(self._clock()),
                         "sent": self.n_frames_sent, "dropped": self.n_frames_dropped})

    def close(self) -> None:
        for client in list(self._clients.values()):
            self._drop(client, "server stopped")
        self._selector.close()
        self._listener.close()
        if self._log:
            self._log.close()
            self._log = None

    def __enter__(self) -> SocketcandServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- the bus ----------------------------------------------------------------------------
    def _tick(self, now: float) -> None:
        self._bus_off_events(now)
        bus_off = not math.isnan(self._bus_off_until) and now < self._bus_off_until
        for frame in self.rig_bus.tick():
            n = self.rig_bus.n_generated(frame.name)
            if bus_off:
                frame.status = "bus_off"
            elif self.faults.drop_every and n % self.faults.drop_every == 0:
                frame.status = "dropped"
            if frame.status == "sent":
                self._broadcast(frame_text(frame.frame_id, frame.is_extended, frame.data, now))
                self.n_frames_sent += 1
            else:
                self.n_frames_dropped += 1
            self._write_log({"kind": "frame", "t": socketcand_time(now), "name": frame.name,
                             "id": frame.frame_id, "extended": frame.is_extended,
                             "data": frame.data.hex(), "counter": frame.counter,
                             "signals": frame.signals, "values": frame.values,
                             "status": frame.status})
        if self._log:
            self._log.flush()

    def _bus_off_events(self, now: float) -> None:
        if self._bus_off_done or math.isnan(self._first_raw_at):
            return
        if math.isnan(self._bus_off_until):
            if now >= self._first_raw_at + self.faults.bus_off_at_s:
                self._bus_off_until = now + self.faults.bus_off_duration_s
                self._broadcast(error_text(CAN_ERR_BUSOFF, now))
                self._write_log({"kind": "bus_off", "t": socketcand_time(now)})
        elif now >= self._bus_off_until:
            self._bus_off_done = True
            self._broadcast(error_text(CAN_ERR_RESTARTED, now))
            self._write_log({"kind": "restarted", "t": socketcand_time(now)})

    def _broadcast(self, text: str) -> None:
        payload = text.encode("ascii")
        now = self._clock()
        for client in list(self._clients.values()):
            if client.state == "raw" and now >= client.frames_from:
                client.outbox += payload
                self._flush(client)

    # ---- clients ----------------------------------------------------------------------------
    def _accept(self) -> None:
        try:
            sock, peer = self._listener.accept()
        except BlockingIOError:
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client = _Client(sock=sock, peer=f"{peer[0]}:{peer[1]}")
        self._clients[sock.fileno()] = client
        self._selector.register(sock, selectors.EVENT_READ, client)
        self._write_log({"kind": "client", "event": "connected", "peer": client.peer,
                         "t": socketcand_time(self._clock())})
        self._reply(client, "< hi >")

    def _service(self, client: _Client, mask: int) -> None:
        if mask & selectors.EVENT_WRITE:
            self._flush(client)
        if not mask & selectors.EVENT_READ or client.sock.fileno() not in self._clients:
            return
        try:
            chunk = client.sock.recv(4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._drop(client, f"receive failed: {exc}")
            return
        if not chunk:
            self._drop(client, "closed by the client")
            return
        client.inbox += chunk.decode("ascii", errors="replace")
        while (start := client.inbox.find("<")) != -1 and (end := client.inbox.find(">", start)) != -1:
            command = client.inbox[start + 1:end].split()
            client.inbox = client.inbox[end + 1:]
            self._command(client, command)
        if len(client.inbox) > 4096:  # no closing '>' in sight: garbage
            client.inbox = ""

    def _command(self, client: _Client, words: list[str]) -> None:
        if not words:
            return
        verb = words[0]
        if client.state == "greeted" and verb == "open":
            if len(words) == 2 and words[1] == self.channel:
                client.state = "opened"
                self._reply(client, "< ok >")
            else:
                self._reply(client, f"< error could not open bus {' '.join(words[1:])} >")
        elif client.state == "opened" and verb == "rawmode":
            client.state = "raw"
            client.frames_from = self._clock() + RAWMODE_SETTLE_S
            if math.isnan(self._first_raw_at):
                self._first_raw_at = client.frames_from
            self._reply(client, "< ok >")
            self._write_log({"kind": "client", "event": "rawmode", "peer": client.peer,
                             "t": socketcand_time(self._clock())})
        elif verb == "echo":
            self._reply(client, "< echo >")
        elif client.state == "raw" and verb == "send":
            self._received_frame(client, words)
        else:
            self._reply(client, f"< error unsupported command {verb} >")

    def _received_frame(self, client: _Client, words: list[str]) -> None:
        try:
            ident, length = words[1], int(words[2], 16)
            data = bytes(int(b, 16) for b in words[3:3 + length])
            frame_id = int(ident, 16)
        except (IndexError, ValueError):
            self._write_log({"kind": "bad_send", "peer": client.peer, "text": " ".join(words)})
            return
        decoded = self.rig_bus.apply_command(frame_id, len(ident) > 3, data)
        self._write_log({"kind": "command" if decoded is not None else "ignored_send",
                         "t": socketcand_time(self._clock()), "id": frame_id,
                         "data": data.hex(), "signals": decoded, "peer": client.peer})

    def _reply(self, client: _Client, text: str) -> None:
        client.outbox += text.encode("ascii")
        self._flush(client)

    def _flush(self, client: _Client) -> None:
        try:
            while client.outbox:
                sent = client.sock.send(client.outbox)
                del client.outbox[:sent]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError as exc:
            self._drop(client, f"send failed: {exc}")
            return
        if len(client.outbox) > MAX_CLIENT_BACKLOG_BYTES:
            self._drop(client, "too slow: output backlog over 4 MiB")
            return
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if client.outbox else 0)
        self._selector.modify(client.sock, events, client)

    def _drop(self, client: _Client, why: str) -> None:
        self._clients.pop(client.sock.fileno(), None)
        try:
            self._selector.unregister(client.sock)
        except (KeyError, ValueError):
            pass
        client.sock.close()
        self._write_log({"kind": "client", "event": "closed", "peer": client.peer, "why": why,
                         "t": socketcand_time(self._clock())})

    def _write_log(self, record: dict) -> None:
        if self._log:
            self._log.write(json.dumps(record) + "\n")
