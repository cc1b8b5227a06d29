"""CanSource on python-can's in-process ``virtual`` bus: configuration, decoding, rolling-counter
gaps, error frames, silence, setpoint frames. (The socketcand path against a real server process
is tests/test_can_socketcand.py.)"""
from __future__ import annotations

import itertools
import time
from pathlib import Path

import can
import numpy as np
import pytest

from daq.candecode import load_dbc
from daq.sources import get_source_class, open_source
from daq.sources.can import CanSource, error_classes, frames_lost
from rigsim.errors import ConfigError

RIG_DBC = Path(__file__).resolve().parents[1] / "rigsim" / "rigs" / "rig.dbc"
_channels = itertools.count()


@pytest.fixture
def bus_pair():
    """A CanSource and a second node on a fresh virtual channel."""
    channel = f"rig-test-{next(_channels)}-{time.time_ns()}"
    source = CanSource(interface="virtual", channel=channel, silence_timeout_s=5.0)
    node = can.Bus(interface="virtual", channel=channel)
    source.start(time.time_ns())
    yield source, node
    source.stop()
    node.shutdown()


def _send_temps(node, counters, front=30.0):
    message = load_dbc(RIG_DBC).get_message_by_name("RIG_BEARING_TEMP")
    sent = []
    for i, counter in enumerate(counters):
        values = {"bearing_temp_front": front + 0.01 * i, "bearing_temp_rear": 25.0,
                  "bearing_temp_counter": counter}
        node.send(can.Message(arbitration_id=message.frame_id, is_extended_id=False,
                              data=message.encode(values)))
        sent.append(message.decode(message.encode(values))["bearing_temp_front"])
    return sent


def _read_all(source, until_frames: int, timeout_s: float = 3.0):
    series, events, n = {}, [], 0
    end = time.monotonic() + timeout_s
    while n < until_frames and time.monotonic() < end:
        out = source.read(0.05)
        events += out.events
        n += 0 if out.can_frames is None else len(out.can_frames)
        for chunk in out.series:
            series.setdefault(chunk.channel, []).extend(chunk.value)
    return series, events, n


def test_registry_and_channels():
    assert get_source_class("can") is CanSource
    source = open_source("can", interface="virtual", channel="x")
    channels = {c.name: c for c in source.channels()}
    assert set(channels) == {"bearing_temp_front", "bearing_temp_rear", "ambient_temp",
                             "spindle_speed", "heater_power"}  # no counters, no commands
    front = channels["bearing_temp_front"]
    assert (front.role, front.unit, front.location, front.kind, front.source) == (
        "bearing_temperature", "degC", "front_bearing", "series",
        "RIG_BEARING_TEMP.bearing_temp_front")
    assert channels["spindle_speed"].unit == "rpm" and channels["heater_power"].unit == "W"
    assert source.dbc_text == RIG_DBC.read_text()
    with pytest.raises(ConfigError, match="does not take the option"):
        open_source("can", interface="virtual", sample_rate=3)


def test_python_can_configuration_sources(tmp_path, monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    assert CanSource()._config["channel"] == "from-env"
    assert CanSource(channel="given")._config["channel"] == "given"  # arguments win
    monkeypatch.delenv("CAN_INTERFACE")
    monkeypatch.delenv("CAN_CHANNEL")
    ini = tmp_path / "can.ini"
    ini.write_text("[default]\ninterface = socketcand\nchannel = vcan1\nhost = 127.0.0.1\n"
                   "port = 29537\n")
    config = CanSource(config_file=str(ini))._config
    assert (config["interface"], config["channel"], config["port"]) == ("socketcand", "vcan1", 29537)
    config = CanSource(interface="socketcand", bus_options={"host": "h", "port": "1234",
                                                            "tcp_tune": "True"})._config
    assert config["port"] == 1234 and config["tcp_tune"] is True  # cast as python-can does
    with pytest.raises(ConfigError, match="unknown CAN interface 'nosuch'"):
        CanSource(interface="nosuch")
    with pytest.raises(ConfigError, match="no CAN interface given"):
        CanSource(config_file=str(tmp_path / "empty.ini"))
    with pytest.raises(ConfigError, match="socketcand needs host and port"):
        CanSource(interface="socketcand", channel="vcan0").start(0)


def test_rig_description_names_the_dbc(tmp_path):
    (tmp_path / "other.dbc").write_text((Path(__file__).parent / "data" /
                                         "can_layouts.dbc").read_text())
    rig = tmp_path / "rig.toml"
    rig.write_text('[can]\ndbc = "other.dbc"\n')
    source = CanSource(interface="virtual", channel="x", rig_path=str(rig))
    assert "le_u12" in {c.name for c in source.channels()}


def test_series_and_counter_gaps(bus_pair):
    source, node = bus_pair
    counters = [250, 251, 252, 253, 254, 255, 0, 1, 3, 4, 8, 9]  # wrap: no gap; 2 and 5-7 lost
    sent = _send_temps(node, counters)
    series, events, n = _read_all(source, len(counters))
    assert n == len(counters)
    assert series["bearing_temp_front"] == sent
    gaps = [(e.channel, e.value) for e in events if e.kind == "gap"]
    assert gaps == [("RIG_BEARING_TEMP", 1.0), ("RIG_BEARING_TEMP", 3.0)]
    # the counter state carries over between reads
    _send_temps(node, [11])
    _, events, _ = _read_all(source, 1)
    assert [(e.kind, e.value) for e in events] == [("gap", 1.0)]


def test_error_frames_are_bus_errors_and_recording_goes_on(bus_pair):
    source, node = bus_pair
    _send_temps(node, [0])
    node.send(can.Message(is_error_frame=True, arbitration_id=0x40, data=[0]))
    _send_temps(node, [1, 2])
    series, events, n = _read_all(source, 4)
    assert [(e.kind, e.note) for e in events] == [("bus_error", "error frame: bus-off")]
    assert len(series["bearing_temp_front"]) == 3 and n == 4
    assert error_classes(0x44) == "controller problem, bus-off"


def test_silence_is_one_bus_error_then_a_marker_when_frames_come_again():
    channel = f"quiet-{time.time_ns()}"
    source = CanSource(interface="virtual", channel=channel, silence_timeout_s=0.2,
                       reconnect_interval_s=0.05)
    node = can.Bus(interface="virtual", channel=channel)
    source.start(time.time_ns())
    events = []
    end = time.monotonic() + 1.2  # silence: the bus is reopened several times meanwhile
    while time.monotonic() < end:
        events += source.read(0.05).events
    assert [e.kind for e in events] == ["bus_error"]
    assert events[0].note == "no frames for 0.2 s; reconnecting"
    assert source._n_reopened >= 2
    events, n, counter = [], 0, 0
    end = time.monotonic() + 2.0  # a frame sent while the bus is being reopened is not seen
    while n == 0 and time.monotonic() < end:
        _send_temps(node, [counter])
        counter += 1
        out = source.read(0.05)
        events += out.events
        n += 0 if out.can_frames is None else len(out.can_frames)
    source.stop()
    node.shutdown()
    assert [e.kind for e in events] == ["marker"] and n >= 1
    assert events[0].note.startswith("frames again after 1.")


def test_setpoint_frames(bus_pair):
    source, node = bus_pair
    db = load_dbc(RIG_DBC)
    assert source.send_setpoint(temperature_C=45.0, speed_rpm=5000.0)
    received = [node.recv(1.0), node.recv(1.0)]
    decoded = [db.decode_message(m.arbitration_id, m.data) for m in received]
    assert decoded == [{"heater_setpoint": 45.0}, {"spindle_speed_command": 5000.0}]
    with pytest.raises(ConfigError, match="heater_setpoint = 900"):
        source.send_setpoint(temperature_C=900.0)
    assert source.send_setpoint() is False
    no_commands = CanSource(interface="virtual", channel="x",
                            dbc=Path(__file__).parent / "data" / "can_layouts.dbc")
    assert no_commands.send_setpoint(temperature_C=30.0) is False


def test_frames_lost_from_counter_and_time():
    assert frames_lost(0, 0.1, 0.1, 256) == (0, "")
    assert frames_lost(3, 0.4, 0.1, 256) == (3, "")
    assert frames_lost(3, 0.0, 0.1, 256) == (3, "")  # frames in a burst: the counter counts
    assert frames_lost(3, 0.4, None, 256) == (3, "")  # no cycle time: the counter alone
    assert frames_lost(0, 25.7, 0.1, 256) == (256, "")  # a whole turn hidden in the counter
    assert frames_lost(4, 26.1, 0.1, 256) == (260, "")
    lost, how = frames_lost(198, 1.6, 0.1, 256)  # the sender restarted: counter says 198
    assert (lost, how) == (15, "counter restarted; counted from the time gap")
    assert frames_lost(1, 0.9, 0.1, 256) == (1, "")  # a stalled sender stamps late: counter
    assert frames_lost(3, 1.6, 0.1, 256, across_reopen=True) == (
        15, "bus reopened; counted from the time gap")
    assert frames_lost(255, 0.0, 0.1, 256) == (0, "")  # the same frame twice
    assert frames_lost(255, 25.6, 0.1, 256) == (255, "")  # or 255 really lost


def test_decoded_frames_are_kept_raw(bus_pair):
    source, node = bus_pair
    _send_temps(node, [5])
    frames = None
    end = time.monotonic() + 2.0
    while frames is None and time.monotonic() < end:
        frames = source.read(0.05).can_frames
    assert frames is not None and len(frames) == 1
    assert frames["arbitration_id"][0] == 0x100 and frames["dlc"][0] == 8
    assert frames["data"][0, 7] == 5 and not np.any(frames["data"][0, 8:])
    assert abs(frames["t_s"][0] - source.now_s()) < 1.0
