"""daq.candecode against cantools' own decode_message, frame by frame.

The layouts DBC (tests/data/can_layouts.dbc) has every kind of signal cantools decodes: Intel and
Motorola byte order off byte boundaries, signed, 1 to 64 bits, IEEE float32/float64, a
multiplexer, a 3-byte message and a 64-byte CAN FD message whose signals cross the 8-byte word.
"""
from __future__ import annotations

from pathlib import Path

import cantools
import numpy as np
import pytest

from daq.candecode import CAN_FRAME_DTYPE, MessageDecoder, decode_frames, load_dbc
from rigsim.errors import BadFileError

DATA = Path(__file__).parent / "data"
RIG_DBC = Path(__file__).resolve().parents[1] / "rigsim" / "rigs" / "rig.dbc"


def _random_frames(db, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    frames = np.zeros(n, CAN_FRAME_DTYPE)
    which = rng.integers(0, len(db.messages), n)
    for i, message in enumerate(db.messages):
        frames["arbitration_id"][which == i] = message.frame_id
        frames["is_extended"][which == i] = message.is_extended_frame
        frames["dlc"][which == i] = message.length
    frames["data"] = rng.integers(0, 256, (n, 64), dtype=np.uint8)
    frames["t_s"] = np.arange(n) * 1e-3
    return frames


def _same(value: float, reference) -> bool:
    reference = float(reference)
    return value == reference or (np.isnan(value) and np.isnan(reference))


def test_identical_to_cantools_for_every_layout():
    db = load_dbc(DATA / "can_layouts.dbc")
    frames = _random_frames(db, 12_000, seed=3)
    decoded = decode_frames(frames, db)
    assert set(decoded) == {m.name for m in db.messages}
    n_compared = 0
    for name, result in decoded.items():
        message = db.get_message_by_name(name)
        for j, row in enumerate(result.index):
            data = bytes(frames["data"][row, :message.length])
            try:
                reference = message.decode(data, decode_choices=False)
            except cantools.database.DecodeError:  # a multiplexer id the DBC does not know
                assert all(np.isnan(result.signals[s.name][j]) for s in message.signals
                           if s.multiplexer_signal)
                continue
            for signal in message.signals:
                value = result.signals[signal.name][j]
                if signal.name in reference:
                    assert _same(value, reference[signal.name]), (name, signal.name, data.hex())
                    n_compared += 1
                else:  # not selected by the multiplexer
                    assert np.isnan(value) and not result.present[signal.name][j]
    assert n_compared > 20_000


def test_extreme_raw_values_of_every_layout():
    """All-zero and all-one bytes: sign bits, full 64-bit words, NaN and infinite floats."""
    db = load_dbc(DATA / "can_layouts.dbc")
    for fill in (0x00, 0xFF, 0x80, 0x7F):
        for message in db.messages:
            decoder = MessageDecoder(message)
            data = np.full((1, message.length), fill, dtype=np.uint8)
            values, _ = decoder.decode(data)
            try:
                reference = message.decode(bytes(data[0]), decode_choices=False)
            except cantools.database.DecodeError:
                continue
            for name, expected in reference.items():
                assert _same(values[name][0], expected), (message.name, name, hex(fill))


def test_rig_messages_decode_what_cantools_encoded():
    db = load_dbc(RIG_DBC)
    message = db.get_message_by_name("RIG_BEARING_TEMP")
    physical = [(22.5, 21.25, 0), (60.01, -39.99, 255), (615.35, -40.0, 7)]
    frames = np.zeros(len(physical), CAN_FRAME_DTYPE)
    frames["arbitration_id"] = message.frame_id
    frames["dlc"] = 8
    for row, (front, rear, counter) in zip(frames, physical):
        row["data"][:8] = np.frombuffer(message.encode({
            "bearing_temp_front": front, "bearing_temp_rear": rear,
            "bearing_temp_counter": counter}), dtype=np.uint8)
    result = decode_frames(frames, db)["RIG_BEARING_TEMP"]
    np.testing.assert_allclose(result.signals["bearing_temp_front"], [22.5, 60.01, 615.35],
                               atol=0.005)
    np.testing.assert_allclose(result.signals["bearing_temp_rear"], [21.25, -39.99, -40.0],
                               atol=0.005)
    assert result.signals["bearing_temp_counter"].tolist() == [0, 255, 7]


def test_short_error_and_unknown_frames_are_not_decoded():
    db = load_dbc(RIG_DBC)
    frames = np.zeros(5, CAN_FRAME_DTYPE)
    frames["arbitration_id"] = [0x100, 0x100, 0x100, 0x7FF, 0x100]
    frames["dlc"] = [8, 4, 8, 8, 8]
    frames["is_error"] = [0, 0, 0, 0, 1]
    frames["is_extended"] = [0, 0, 1, 0, 0]  # row 2: an extended 0x100 is another message
    result = decode_frames(frames, db)
    assert list(result) == ["RIG_BEARING_TEMP"]
    assert result["RIG_BEARING_TEMP"].index.tolist() == [0]
    assert result["RIG_BEARING_TEMP"].n_short == 1


def test_bad_dbc_is_one_clear_line(tmp_path):
    with pytest.raises(BadFileError, match=r"cannot read CAN database .*nope.dbc"):
        load_dbc(tmp_path / "nope.dbc")
    bad = tmp_path / "bad.dbc"
    bad.write_text("BO_ 100 X: 8 A\n SG_ s : 0|99@1+ (1,0) [0|0] \"\" B\n")
    with pytest.raises(BadFileError) as error:
        load_dbc(bad)
    assert "is not a valid DBC database" in str(error.value)
    assert "\n" not in str(error.value)
