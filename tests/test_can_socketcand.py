"""Reliability of the CAN path against real processes on 127.0.0.1.

The server is ``rig serve-can`` in a subprocess (the software rig behind the socketcand gateway of
``rigsim.gateway``); the CAN source runs here and talks to it through python-can's own socketcand
client. What the server sent is in
its JSON-lines log: the tests compare the received series, the gap events and the bus errors with
it. Every wait has a deadline; every process is stopped by the test that started it.
"""
from __future__ import annotations

import time
from collections import defaultdict

import numpy as np
import pytest
from can_helpers import ROOT, frames_in_log, read_log, start_server, stop_process

from daq.sources import open_source
from rigsim.errors import DriverError

T0_NS = time.time_ns()


def _source(port: int, **extra):
    return open_source("can", interface="socketcand", channel="vcan0",
                       bus_options={"host": "127.0.0.1", "port": str(port)}, **extra)


def _record(source, seconds: float, until=None, got=None):
    """Read for ``seconds`` (or until ``until(collected)`` is true), adding to ``got``."""
    if got is None:
        got = {"series": defaultdict(lambda: ([], [])), "events": [], "frames": None}
    frames = [] if got["frames"] is None else [got["frames"]]
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        out = source.read(0.1)
        for chunk in out.series:
            got["series"][chunk.channel][0].extend(chunk.t_s)
            got["series"][chunk.channel][1].extend(chunk.value)
        got["events"] += out.events
        if out.can_frames is not None:
            frames.append(out.can_frames)
        if until is not None and until(got):
            break
    got["frames"] = np.concatenate(frames) if frames else None
    return got


def _t_session(stamp: str) -> float:
    return float(stamp) - T0_NS / 1e9


@pytest.fixture(scope="module")
def faulty_bus(tmp_path_factory):
    """``rig serve-can`` dropping every 5th frame of each message and going bus-off for 0.5 s
    1.5 s after the source connected; the source records 2.6 s, sends a heater setpoint and a
    speed command, and records until the rig answers (at most 3 s more)."""
    log = tmp_path_factory.mktemp("faulty") / "server.jsonl"
    proc, port = start_server("--drop-every", "5", "--bus-off-at", "1.5", "--bus-off-duration",
                              "0.5", "--duration", "30", log=log)
    try:
        source = _source(port)
        source.start(T0_NS)
        got = _record(source, 2.6)
        got["setpoint_accepted"] = source.send_setpoint(temperature_C=42.5, speed_rpm=10000.0)
        got["setpoint_t_s"] = source.now_s()

        def answered(g):  # the spindle ramps towards the command, the heater starts heating
            return (max(g["series"]["spindle_speed"][1], default=0) > 1000
                    and max(g["series"]["heater_power"][1], default=0) > 0)

        _record(source, 3.0, until=answered, got=got)
        source.stop()
    finally:
        stop_process(proc)
    return got, read_log(log)


def test_series_carry_the_values_the_server_sent(faulty_bus):
    got, log = faulty_bus
    # the socketcand timestamp and the signal name identify the frame
    sent = {(round(_t_session(r["t"]), 6), name): r
            for r in frames_in_log(log, "sent") for name in r["signals"]}
    ranges = {c.name: (c.range_min, c.range_max) for c in _source(1).channels()}
    n_checked = 0
    for name, (t_s, values) in got["series"].items():
        assert len(t_s) >= 15, name
        for t, value in zip(t_s, values):
            frame = sent[round(t, 6), name]
            assert value == frame["signals"][name]  # bit-exact: same bytes, same decoding
            # and the rig's own value, within the DBC's resolution (a sensor saturates)
            expected = min(max(frame["values"][name], ranges[name][0]), ranges[name][1])
            assert abs(value - expected) <= 0.5 * _resolution(name) + 1e-9
            n_checked += 1
    assert n_checked >= 75


def test_the_server_sent_what_the_rig_with_that_seed_computes(faulty_bus):
    from rigsim.rig import Rig

    _, log = faulty_bus
    rig = Rig.from_file(None, seed=0)  # the server's rig: default rig, seed 0
    sig_to_channel = {"bearing_temp_front": "temp_bearing_front",
                      "bearing_temp_rear": "temp_bearing_rear", "ambient_temp": "temp_ambient",
                      "spindle_speed": "spindle_speed", "heater_power": "heater_power"}
    first_command = next(i for i, r in enumerate(log) if r["kind"] == "command")
    before = frames_in_log(log[:first_command])  # the rig of this test gets no commands
    temps = [r for r in before if r["name"] == "RIG_BEARING_TEMP"]
    ambient = [r for r in before if r["name"] == "RIG_AMBIENT"]
    assert len(temps) >= 20
    for tick, (temp, amb) in enumerate(zip(temps, ambient)):  # one frame per 0.1 s tick
        slow = rig.advance(0.1)
        assert temp["counter"] == tick % 256
        for record in (temp, amb):
            for signal, value in record["values"].items():
                assert value == slow[sig_to_channel[signal]][1][-1], (tick, signal)


def _resolution(signal: str) -> float:
    return {"spindle_speed": 0.01, "heater_power": 0.1}.get(signal, 0.01)


def test_dropped_frames_are_counted_exactly(faulty_bus):
    got, log = faulty_bus
    received = got["frames"]
    gaps = defaultdict(float)
    for event in got["events"]:
        if event.kind == "gap":
            gaps[event.channel] += event.value
    frames = frames_in_log(log)
    names = {r["name"] for r in frames}
    assert len(names) == 4
    for name in names:
        ids = {r["id"] for r in frames if r["name"] == name}
        mine = received[np.isin(received["arbitration_id"], list(ids)) & (received["is_error"] == 0)]
        first, last = mine["t_s"].min(), mine["t_s"].max()
        withheld = [r for r in frames if r["name"] == name and r["status"] != "sent"
                    and first < _t_session(r["t"]) < last]
        assert len(withheld) >= 8  # the drops and the bus-off both happened while recording
        assert gaps[name] == len(withheld), name


def test_bus_off_is_logged_and_recording_goes_on(faulty_bus):
    got, log = faulty_bus
    bus_off_t = _t_session(next(r for r in log if r["kind"] == "bus_off")["t"])
    errors = [e for e in got["events"] if e.kind == "bus_error"]
    assert [e.note for e in errors] == ["error frame: bus-off", "error frame: controller restarted"]
    assert errors[0].t_s == pytest.approx(bus_off_t, abs=1e-6)
    assert errors[0].value == 0x40
    frames = got["frames"]
    assert np.count_nonzero(frames["is_error"]) == 2  # kept in /can/frames too
    after = frames[(frames["is_error"] == 0) & (frames["t_s"] > bus_off_t + 0.6)]
    assert len(after) >= 12  # three more periods of all four messages at least


def test_a_server_restart_is_survived_with_a_gap(tmp_path):
    log1, log2 = tmp_path / "first.jsonl", tmp_path / "second.jsonl"
    proc, port = start_server("--duration", "20", log=log1)
    source = _source(port, silence_timeout_s=0.5, reconnect_interval_s=0.1)
    restarted = None
    try:
        wrong = open_source("can", interface="socketcand", channel="vcan9",
                            bus_options={"host": "127.0.0.1", "port": str(port)})
        with pytest.raises(DriverError) as error:  # the server serves vcan0 only
            wrong.start(T0_NS)
        assert str(error.value) == (f"cannot open CAN bus socketcand at 127.0.0.1:{port}: "
                                    "Expected '< ok >' got: '< error could not open bus vcan9 >'")
        source.start(T0_NS)
        before = _record(source, 1.0)
        stop_process(proc)
        cpu_s, wall_s = time.process_time(), time.monotonic()
        after = _record(source, 1.0)  # nobody listens: python-can's client would spin here
        cpu_fraction = (time.process_time() - cpu_s) / (time.monotonic() - wall_s)
        restarted, _ = start_server("--duration", "20", "--seed", "1", log=log2, port=port)
        _record(source, 8.0, got=after, until=lambda got: any(
            e.kind == "gap" for e in got["events"]) and len(got["series"]["heater_power"][0]) > 5)
    finally:
        source.stop()
        stop_process(proc)
        if restarted is not None:
            stop_process(restarted)
    assert cpu_fraction < 0.25, f"the source used {cpu_fraction:.0%} of a core while the server was down"
    kinds = [e.kind for e in after["events"]]
    assert "bus_error" in kinds and "marker" in kinds  # silence noticed, bus reopened
    assert kinds.index("bus_error") < kinds.index("marker") < kinds.index("gap")
    # the outage is the longest silence in the whole record: frames of the first server may
    # still arrive after it stopped, so "after" does not begin where the outage does
    heard = np.sort(np.concatenate([before["series"]["heater_power"][0],
                                    after["series"]["heater_power"][0]]))
    longest = int(np.argmax(np.diff(heard)))
    outage_frames = round((heard[longest + 1] - heard[longest]) / 0.1) - 1
    outage_middle_s = 0.5 * (heard[longest] + heard[longest + 1])
    gaps = [e for e in after["events"] if e.kind == "gap"]
    assert {e.channel for e in gaps} == {"RIG_BEARING_TEMP", "RIG_AMBIENT", "RIG_SPINDLE",
                                         "RIG_HEATER"}
    for gap in gaps:  # the new server's counters start again: the time gap counts
        assert abs(gap.value - outage_frames) <= 1, (gap, outage_frames)
        assert gap.value >= 5
    # and the values are the servers' own: the first's up to the outage, the second's after it
    def sent_by(log):
        return {round(_t_session(r["t"]), 6): r["signals"]["bearing_temp_front"]
                for r in frames_in_log(read_log(log), "sent") if r["name"] == "RIG_BEARING_TEMP"}

    first, second = sent_by(log1), sent_by(log2)
    t_s, values = (np.asarray(a) for a in after["series"]["bearing_temp_front"])
    late = t_s > outage_middle_s
    assert np.count_nonzero(late) >= 3
    assert all(v == second[round(t, 6)] for t, v in zip(t_s[late], values[late]))
    assert all(v == first[round(t, 6)] for t, v in zip(t_s[~late], values[~late]))


def test_setpoint_frames_reach_the_rig(faulty_bus):
    got, log = faulty_bus
    assert got["setpoint_accepted"]
    commands = [r for r in log if r["kind"] == "command"]
    assert [c["signals"] for c in commands] == [{"heater_setpoint": 42.5},
                                                {"spindle_speed_command": 10000.0}]
    t_s, speed = map(np.asarray, got["series"]["spindle_speed"])
    _, power = map(np.asarray, got["series"]["heater_power"])
    assert np.all(speed[t_s < got["setpoint_t_s"]] < 5) and speed.max() > 1000  # at rest: noise
    assert np.all(power[t_s < got["setpoint_t_s"]] == 0) and power.max() > 0


def test_unreachable_server_is_one_clear_line(tmp_path):
    import socket

    with socket.socket() as s:  # a port nobody listens on: bound, never listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        source = _source(port)
        started = time.monotonic()
        with pytest.raises(DriverError) as error:
            source.start(T0_NS)
    assert str(error.value) == f"cannot reach socketcand at 127.0.0.1:{port}: connection refused"
    assert time.monotonic() - started < 2.0  # not python-can's 10 s of retries


def test_a_busy_port_is_one_clear_line(capsys):
    import socket

    from rig.cli import main

    with socket.socket() as other:  # somebody else listens there
        other.bind(("127.0.0.1", 0))
        other.listen(1)
        busy = other.getsockname()[1]
        assert main(["serve-can", "--port", str(busy), "--duration", "1"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"error: cannot serve socketcand on 127.0.0.1:{busy}: address already in use")


def test_serve_can_rejects_a_bad_test_aid_in_one_line(capsys):
    from rig.cli import main

    assert main(["serve-can", "--drop-every", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: drop_every = 1: give 0") and "\n" not in err


# ---- end to end: rig serve-can and rig acquire --source can as two processes ----------------
@pytest.fixture(scope="module")
def acquired(tmp_path_factory):
    """``rig acquire --source can --interface socketcand`` recording 3 s from ``rig serve-can``
    (every 4th frame dropped, a bus-off 1.5 s after the recorder connected)."""
    import subprocess
    import sys

    where = tmp_path_factory.mktemp("acquire")
    log, out = where / "server.jsonl", where / "session.h5"
    proc, port = start_server("--drop-every", "4", "--bus-off-at", "1.5", "--duration", "60",
                              log=log)
    try:
        result = subprocess.run(
            [sys.executable, "-m", "rig.cli", "acquire", "--source", "can", "--interface",
             "socketcand", "--channel", "vcan0", "--bus-option", "host=127.0.0.1",
             "--bus-option", f"port={port}", "--duration", "3", "--out", str(out)],
            cwd=ROOT, capture_output=True, text=True, timeout=90)
    finally:
        stop_process(proc)
    assert result.returncode == 0, result.stderr[-2000:]
    return out, read_log(log)


def test_acquire_records_the_values_and_frames_the_server_sent(acquired):
    from daq.store import open_session, validate

    path, log = acquired
    assert validate(path) == []
    with open_session(path) as session:
        assert session.attrs["exit_status"] == "success"
        t0_s = session.attrs["t0_ns"] / 1e9
        sent = {(round(float(r["t"]) - t0_s, 6), name): value
                for r in frames_in_log(log, "sent") for name, value in r["signals"].items()}
        assert set(session.series_names) == {"bearing_temp_front", "bearing_temp_rear",
                                             "ambient_temp", "spindle_speed", "heater_power"}
        for name in session.series_names:
            t_s, values = session.series_arrays(name)
            assert len(t_s) >= 10, name
            assert all(v == sent[round(t, 6), name] for t, v in zip(t_s, values)), name
        assert session.series("bearing_temp_front").attrs["role"] == "bearing_temperature"
        frames = session.can_frames()
        assert session.can_dbc == (ROOT / "rigsim" / "rigs" / "rig.dbc").read_text()
        one_series_per_message = ("bearing_temp_front", "ambient_temp", "spindle_speed",
                                  "heater_power")
        n_decoded = sum(len(session.series_arrays(n)[0]) for n in one_series_per_message)
    assert np.count_nonzero(frames["is_error"] == 0) == n_decoded  # every frame kept raw
    assert frames["arbitration_id"][frames["is_error"] == 1].tolist() == [0x40, 0x100]


def test_acquire_writes_the_gap_and_bus_error_events(acquired):
    from daq.store import open_session

    path, log = acquired
    with open_session(path) as session:
        events = session.events()
        frames = session.can_frames()
        t0_s = session.attrs["t0_ns"] / 1e9
    data = frames[frames["is_error"] == 0]
    gaps = events[events["kind"] == "gap"]
    for name in ("RIG_BEARING_TEMP", "RIG_AMBIENT", "RIG_SPINDLE", "RIG_HEATER"):
        mine = [r for r in frames_in_log(log) if r["name"] == name]
        t = data["t_s"][data["arbitration_id"] == mine[0]["id"]]
        withheld = [r for r in mine if r["status"] != "sent"
                    and t.min() < float(r["t"]) - t0_s < t.max()]
        assert len(withheld) >= 5
        assert gaps[gaps["channel"] == name]["value"].sum() == len(withheld), name
    notes = events[events["kind"] == "bus_error"]["note"].tolist()
    assert notes == ["error frame: bus-off", "error frame: controller restarted"]
