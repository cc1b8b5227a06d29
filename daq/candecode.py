"""Vectorised decoding of logged CAN frames, message by message.

A session's ``/can/frames`` (SCHEMA 1.7) can hold millions of frames. Decoding them one at a time
with :meth:`cantools.database.Database.decode_message` costs some ten microseconds each; here the
frames of one message are gathered into a 2-D byte array, packed into one 64-bit word per frame
and every signal is cut out of that word with a shift and a mask for all frames at once. The
values are identical to cantools' (same raw integers, same ``raw * scale + offset`` in float64).

Bit numbering follows the DBC convention, as cantools does:

- little endian (Intel, ``@1``): ``start`` is the least significant bit, counted from bit 0 of
  byte 0 upwards through the frame read as one little-endian integer;
- big endian (Motorola, ``@0``): ``start`` is the most significant bit in the "sawtooth"
  numbering (bit 7 of byte 0 is 7, bit 0 of byte 1 is 8); in network order (bit 0 = MSB of
  byte 0) it is ``8 * (start // 8) + 7 - start % 8``.

Multiplexed signals are decoded where their multiplexer selects them and are NaN elsewhere
(cantools leaves them out of its dict; it raises on a multiplexer value it does not know, which
here simply leaves every multiplexed signal NaN). Frames shorter than the message are not decoded
(cantools raises on them) and are counted in :attr:`DecodedMessage.n_short`; longer frames are cut
to the message length, as cantools does by default.

Reference: Vector Informatik, "DBC File Format Documentation", version 1.0.5 (2007), section 8.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from daq.store import CAN_FRAME_DTYPE  # the fields of /can/frames (SCHEMA 1.7)
from rigsim.errors import BadFileError

__all__ = ["CAN_FRAME_DTYPE", "DecodedMessage", "MessageDecoder", "decode_frames", "frame_keys",
           "load_dbc", "message_key"]


def load_dbc(source: str | Path, *, is_text: bool = False):
    """A cantools database from a DBC file (or, with ``is_text``, from its text).

    Raises :class:`BadFileError` with one line when the file is missing or not a DBC database.
    """
    import cantools  # heavy; only the CAN code needs it

    where = "DBC text" if is_text else str(source)
    try:
        text = source if is_text else Path(source).read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise BadFileError(f"cannot read CAN database {where}: {exc.strerror or exc}") from None
    try:
        return cantools.database.load_string(text, database_format="dbc", strict=True)
    except Exception as exc:  # noqa: BLE001 - cantools' parsers raise many error types
        first_line = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise BadFileError(f"{where} is not a valid DBC database: {first_line}") from None


@dataclass(frozen=True)
class _SignalLayout:
    """Where one signal sits in its frame and how its raw integer becomes a value."""

    name: str
    byte_order: str  # "little_endian" | "big_endian"
    first_bit: int  # little endian: the LSB (DBC start); big endian: the MSB in network order
    length: int
    is_signed: bool
    is_float: bool
    scale: float
    offset: float
    identity: bool  # scale 1, offset 0: cantools returns the raw value untouched
    multiplexer: str | None  # the multiplexer signal that selects this one
    multiplexer_ids: tuple[int, ...]


def _layout(signal) -> _SignalLayout:
    if signal.byte_order == "big_endian":
        first_bit = 8 * (signal.start // 8) + 7 - signal.start % 8
    else:
        first_bit = signal.start
    conversion = signal.conversion
    identity = conversion.scale == 1 and conversion.offset == 0
    return _SignalLayout(
        name=signal.name, byte_order=signal.byte_order, first_bit=first_bit,
        length=signal.length, is_signed=signal.is_signed, is_float=conversion.is_float,
        scale=conversion.scale, offset=conversion.offset, identity=identity,
        multiplexer=signal.multiplexer_signal,
        multiplexer_ids=tuple(signal.multiplexer_ids or ()),
    )


def _mask(length: int) -> np.uint64:
    return np.uint64(0xFFFF_FFFF_FFFF_FFFF if length >= 64 else (1 << length) - 1)


def _raw_from_words(layout: _SignalLayout, word_le: np.ndarray, word_be: np.ndarray) -> np.ndarray:
    """Raw unsigned integers of a signal inside the first 8 bytes of the frames."""
    if layout.byte_order == "little_endian":
        raw = word_le >> np.uint64(layout.first_bit)
    else:
        raw = word_be >> np.uint64(64 - layout.first_bit - layout.length)
    return raw & _mask(layout.length)


def _raw_from_bytes(layout: _SignalLayout, data: np.ndarray) -> np.ndarray:
    """Raw unsigned integers of a signal anywhere in a long (CAN FD) frame.

    The bytes the signal spans (at most 9 for a 64-bit signal off a byte boundary) are packed
    into a word; a ninth byte is folded in separately so that no bit falls off the 64-bit word.
    """
    n = layout.length
    if layout.byte_order == "little_endian":
        first_byte = layout.first_bit // 8
        last_byte = (layout.first_bit + n - 1) // 8
        shift = layout.first_bit % 8
        word = np.zeros(len(data), dtype=np.uint64)
        for i, byte in enumerate(range(first_byte, min(first_byte + 8, last_byte + 1))):
            word |= data[:, byte].astype(np.uint64) << np.uint64(8 * i)
        raw = word >> np.uint64(shift)
        if last_byte - first_byte == 8:
            raw |= data[:, last_byte].astype(np.uint64) << np.uint64(64 - shift)
    else:
        first_byte = layout.first_bit // 8
        last_bit = layout.first_bit + n - 1
        last_byte = last_bit // 8
        shift = 7 - last_bit % 8  # unused low bits of the last byte
        span = last_byte - first_byte + 1
        word = np.zeros(len(data), dtype=np.uint64)
        for i, byte in enumerate(range(first_byte, first_byte + min(span, 8))):
            word |= data[:, byte].astype(np.uint64) << np.uint64(8 * (min(span, 8) - 1 - i))
        if span == 9:
            raw = (word << np.uint64(8 - shift)) | (data[:, last_byte].astype(np.uint64)
                                                    >> np.uint64(shift))
        else:
            raw = word >> np.uint64(shift)
    return raw & _mask(n)


def _to_values(layout: _SignalLayout, raw: np.ndarray) -> np.ndarray:
    """Physical values (float64) from raw integers, exactly as cantools converts them."""
    if layout.is_float:
        if layout.length == 64:
            value = raw.view(np.float64)
        elif layout.length in (16, 32):
            narrow = np.float32 if layout.length == 32 else np.float16
            unsigned = np.uint32 if layout.length == 32 else np.uint16
            with np.errstate(invalid="ignore"):  # signalling NaNs widen to quiet NaNs
                value = raw.astype(unsigned).view(narrow).astype(np.float64)
        else:
            raise BadFileError(f"float signal {layout.name} has {layout.length} bits "
                               f"(IEEE floats have 16, 32 or 64)")
    elif layout.is_signed:
        signed = raw.view(np.int64) if layout.length == 64 else raw.astype(np.int64)
        if layout.length < 64:
            sign_bit = np.int64(1) << np.int64(layout.length - 1)
            signed = np.where(signed & sign_bit, signed - (sign_bit << np.int64(1)), signed)
        value = signed.astype(np.float64)
    else:
        value = raw.astype(np.float64)
    if layout.identity:
        return value
    if value is raw or not value.flags.writeable or value.base is not None:
        value = value * layout.scale  # a fresh array: the raw words stay untouched
    else:
        value *= layout.scale  # in place: same IEEE operations as raw * scale + offset
    value += layout.offset
    return value


class MessageDecoder:
    """Decodes one DBC message for many frames at once.

    ``MessageDecoder(message)`` with a :class:`cantools.database.can.Message`; :meth:`decode`
    takes the frames' data bytes as an ``(n, >= length)`` uint8 array.
    """

    def __init__(self, message) -> None:
        self.message = message
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.is_extended: bool = bool(message.is_extended_frame)
        self.length: int = message.length
        self.layouts = [_layout(s) for s in message.signals]
        self._by_name = {layout.name: layout for layout in self.layouts}

    def decode(self, data: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """``(values, present)``: float64 values per signal, and for multiplexed signals a
        boolean mask of the frames in which their multiplexer selects them (NaN elsewhere).

        ``data``: the frames' bytes, an ``(n, >= length)`` uint8 array.
        """
        data = np.asarray(data, dtype=np.uint8)
        if self.length <= 8:
            head = np.zeros((len(data), 8), dtype=np.uint8)
            width = min(8, data.shape[1])
            head[:, :width] = data[:, :width]
            return self.decode_words(head.view("<u8").ravel())
        raw = {layout.name: _raw_from_bytes(layout, data) for layout in self.layouts}
        return self._finish(raw)

    def decode_words(self, word_le: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """As :meth:`decode` for a message of at most 8 bytes, from the frames' first 8 bytes
        read as one little-endian uint64 each (the fast path)."""
        word_le = np.asarray(word_le, dtype=np.uint64)
        word_be = word_le.byteswap()
        raw = {layout.name: _raw_from_words(layout, word_le, word_be) for layout in self.layouts}
        return self._finish(raw)

    def _finish(self, raw: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        values = {layout.name: _to_values(layout, raw[layout.name]) for layout in self.layouts}
        present: dict[str, np.ndarray] = {}
        for layout in self.layouts:
            if layout.multiplexer is not None:
                mask = self._selected(layout, raw, present)
                values[layout.name] = np.where(mask, values[layout.name], np.nan)
        return values, present

    def _selected(self, layout: _SignalLayout, raw: dict[str, np.ndarray],
                  present: dict[str, np.ndarray]) -> np.ndarray:
        """Frames in which ``layout`` is selected: its multiplexer has one of its ids and the
        multiplexer itself is selected (extended multiplexing nests)."""
        if layout.name in present:
            return present[layout.name]
        mux = self._by_name[layout.multiplexer]
        mask = np.isin(raw[mux.name], np.asarray(layout.multiplexer_ids, dtype=np.uint64))
        if mux.multiplexer is not None:
            mask &= self._selected(mux, raw, present)
        present[layout.name] = mask
        return mask


@dataclass
class DecodedMessage:
    """The decoded frames of one message, in the order they were logged."""

    name: str
    frame_id: int
    is_extended: bool
    index: np.ndarray  # rows of the frames array that were decoded
    t_s: np.ndarray
    signals: dict[str, np.ndarray]  # float64 per signal
    present: dict[str, np.ndarray] = field(default_factory=dict)  # multiplexed signals only
    n_short: int = 0  # frames shorter than the message: not decoded


_NO_MESSAGE = np.uint32(0xFFFF_FFFF)  # the key of error frames: no message has it


def message_key(frame_id: int, is_extended: bool) -> int:
    """The identifier with bit 31 set for extended frames (identifiers have at most 29 bits)."""
    return int(frame_id) | (int(bool(is_extended)) << 31)


def _columns(frames: np.ndarray) -> dict[str, np.ndarray]:
    """The fields the decoder needs, read in one pass over the records.

    A record of ``CAN_FRAME_DTYPE`` starts with t_s, arbitration_id, the four flag bytes and the
    data: its first 24 bytes hold everything an 8-byte message needs, so they are copied out
    once instead of walking the 80-byte records for every field.
    """
    n = len(frames)
    if frames.dtype == CAN_FRAME_DTYPE and frames.flags.c_contiguous and n:
        head = np.ascontiguousarray(frames.view(np.uint8).reshape(n, CAN_FRAME_DTYPE.itemsize)[:, :24])
        return {"t_s": head[:, 0:8].view("<f8").ravel(), "id": head[:, 8:12].view("<u4").ravel(),
                "is_extended": head[:, 12], "is_error": head[:, 14], "dlc": head[:, 15],
                "word": head[:, 16:24].view("<u8").ravel()}
    data8 = np.zeros((n, 8), dtype=np.uint8)
    data8[:, :min(8, frames["data"].shape[1])] = frames["data"][:, :8]
    return {"t_s": frames["t_s"], "id": frames["arbitration_id"].astype("<u4"),
            "is_extended": frames["is_extended"], "is_error": frames["is_error"],
            "dlc": frames["dlc"], "word": data8.view("<u8").ravel()}


def frame_keys(frames: np.ndarray, columns: dict[str, np.ndarray] | None = None) -> np.ndarray:
    """One uint32 per frame telling messages apart (:func:`message_key`); error frames get a
    key no message has."""
    columns = _columns(frames) if columns is None else columns
    keys = columns["id"] | (columns["is_extended"].astype(np.uint32) << np.uint32(31))
    keys[columns["is_error"] != 0] = _NO_MESSAGE
    return keys


def decode_frames(frames: np.ndarray, database, *, messages: list[str] | None = None,
                  decoders: dict[str, MessageDecoder] | None = None) -> dict[str, DecodedMessage]:
    """Decode logged frames (``CAN_FRAME_DTYPE`` rows) with a cantools database.

    Parameters
    ----------
    frames : structured array with the fields of :data:`CAN_FRAME_DTYPE` (SCHEMA 1.7).
    database : :class:`cantools.database.Database` (see :func:`load_dbc`).
    messages : names of the messages to decode; all of the database's by default.
    decoders : prepared :class:`MessageDecoder` objects by message name, to reuse between calls.

    Returns
    -------
    ``{message name: DecodedMessage}`` for every requested message that occurs in ``frames``.
    Error frames and frames of unknown identifiers are not decoded (they stay in ``frames``).
    """
    wanted = database.messages if messages is None else [database.get_message_by_name(name)
                                                         for name in messages]
    columns = _columns(frames)
    keys = frame_keys(frames, columns)
    out: dict[str, DecodedMessage] = {}
    for message in wanted:
        index = np.flatnonzero(keys == np.uint32(message_key(message.frame_id,
                                                             message.is_extended_frame)))
        if len(index) == 0:
            continue
        decoder = (decoders or {}).get(message.name) or MessageDecoder(message)
        long_enough = columns["dlc"][index] >= decoder.length
        n_short = int(len(index) - np.count_nonzero(long_enough))
        if n_short:
            index = index[long_enough]
        if decoder.length <= 8:
            values, present = decoder.decode_words(columns["word"][index])
        else:
            values, present = decoder.decode(frames["data"][index, :decoder.length])
        out[message.name] = DecodedMessage(
            name=message.name, frame_id=message.frame_id,
            is_extended=bool(message.is_extended_frame), index=index,
            t_s=columns["t_s"][index], signals=values, present=present, n_short=n_short)
    return out
