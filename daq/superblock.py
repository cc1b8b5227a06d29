"""Byte-level access to the status flags of an HDF5 superblock (what ``h5clear -s`` does).

A file opened for writing -- in SWMR mode above all -- carries "file consistency" flags in its
superblock (bit 0: open for write, bit 2: open for SWMR write). A writer that dies never clears
them, and the HDF5 library then refuses a normal open ("file is already open for write").
``h5clear`` is not shipped with h5py, so this module does its one job: clear the flags byte of a
version 2 or 3 superblock and store the superblock's new checksum.

Layout of a version 2/3 superblock (HDF5 File Format Specification, section II.A):

    offset  size  field
    0       8     signature  \\x89HDF\\r\\n\\x1a\\n
    8       1     superblock version (2 or 3)
    9       1     size of offsets O
    10      1     size of lengths
    11      1     file consistency (status) flags
    12      4*O   base address, superblock extension address, end-of-file address,
                  root group object header address
    12+4*O  4     checksum: Jenkins lookup3 ``hashlittle`` over all the bytes before it, initval 0

The superblock sits at offset 0, or at 512, 1024, 2048, ... when the file has a user block.
Versions 0 and 1 keep no flags that HDF5 >= 1.10 acts on, so there is nothing to clear in them.
"""
from __future__ import annotations

import io
import os
from dataclasses import dataclass
from pathlib import Path

from rigsim.errors import BadFileError

SIGNATURE = b"\x89HDF\r\n\x1a\n"
FLAGS_OFFSET = 11

_MASK32 = 0xFFFFFFFF


def _rot(x: int, k: int) -> int:
    return ((x << k) | (x >> (32 - k))) & _MASK32


def hashlittle(data: bytes, initval: int = 0) -> int:
    """Bob Jenkins' lookup3 ``hashlittle`` (2006), the checksum of HDF5 metadata.

    Byte-wise form (the same result as the word-wise one on little-endian machines, and the form
    HDF5's ``H5_checksum_lookup3`` uses). Reference: http://burtleburtle.net/bob/c/lookup3.c;
    published vectors: ``hashlittle(b"", 0) == 0xdeadbeef``,
    ``hashlittle(b"Four score and seven years ago", 0) == 0x17770551`` (initval 1: 0xcd628161).
    """
    length = len(data)
    a = b = c = (0xDEADBEEF + length + initval) & _MASK32
    k = 0
    while length > 12:
        a = (a + int.from_bytes(data[k:k + 4], "little")) & _MASK32
        b = (b + int.from_bytes(data[k + 4:k + 8], "little")) & _MASK32
        c = (c + int.from_bytes(data[k + 8:k + 12], "little")) & _MASK32
        # mix(a, b, c)
        a = (a - c) & _MASK32; a ^= _rot(c, 4); c = (c + b) & _MASK32
        b = (b - a) & _MASK32; b ^= _rot(a, 6); a = (a + c) & _MASK32
        c = (c - b) & _MASK32; c ^= _rot(b, 8); b = (b + a) & _MASK32
        a = (a - c) & _MASK32; a ^= _rot(c, 16); c = (c + b) & _MASK32
        b = (b - a) & _MASK32; b ^= _rot(a, 19); a = (a + c) & _MASK32
        c = (c - b) & _MASK32; c ^= _rot(b, 4); b = (b + a) & _MASK32
        length -= 12
        k += 12
    if length == 0:  # lookup3 returns c unmixed for an empty tail
        return c
    tail = data[k:k + length] + bytes(12 - length)  # the switch's fall-through adds only real bytes
    a = (a + int.from_bytes(tail[0:4], "little")) & _MASK32
    b = (b + int.from_bytes(tail[4:8], "little")) & _MASK32
    c = (c + int.from_bytes(tail[8:12], "little")) & _MASK32
    # final(a, b, c)
    c ^= b; c = (c - _rot(b, 14)) & _MASK32
    a ^= c; a = (a - _rot(c, 11)) & _MASK32
    b ^= a; b = (b - _rot(a, 25)) & _MASK32
    c ^= b; c = (c - _rot(b, 16)) & _MASK32
    a ^= c; a = (a - _rot(c, 4)) & _MASK32
    b ^= a; b = (b - _rot(a, 14)) & _MASK32
    c ^= b; c = (c - _rot(b, 24)) & _MASK32
    return c


@dataclass(frozen=True)
class Superblock:
    """Where the superblock is and what its flags say."""
    offset: int          # byte offset of the signature in the file
    version: int
    status_flags: int    # 0 for versions 0/1 (not kept there)
    size: int            # bytes covered by the checksum, plus the checksum itself (0 for v0/1)
    size_of_offsets: int = 8
    base_address: int = 0
    eof_address: int = 0  # end-of-file address the library stored (relative to base_address)


def read_superblock(path: str | os.PathLike) -> Superblock:
    """Locate the superblock of ``path`` and read its version and status flags.

    Raises BadFileError when the file has no HDF5 signature at 0, 512, 1024, ... or when the
    checksum of a version 2/3 superblock does not match (the file is damaged; do not write).
    """
    path = Path(path)
    size_bytes = path.stat().st_size
    with path.open("rb") as fh:
        offset = 0
        while offset + 8 <= size_bytes:
            fh.seek(offset)
            if fh.read(8) == SIGNATURE:
                break
            offset = 512 if offset == 0 else offset * 2
        else:
            raise BadFileError(f"{path}: no HDF5 superblock signature found; not an HDF5 file")
        head = fh.read(3)
        if len(head) < 3:
            raise BadFileError(f"{path}: truncated HDF5 superblock at byte {offset}")
        version, size_of_offsets = head[0], head[1]
        if version < 2:
            return Superblock(offset, version, 0, 0)
        body_len = 12 + 4 * size_of_offsets
        fh.seek(offset)
        block = fh.read(body_len + 4)
    if len(block) < body_len + 4:
        raise BadFileError(f"{path}: truncated HDF5 superblock at byte {offset}")
    stored = int.from_bytes(block[body_len:body_len + 4], "little")
    if hashlittle(block[:body_len]) != stored:
        raise BadFileError(f"{path}: HDF5 superblock checksum mismatch at byte {offset}; "
                           "the file is damaged")
    o = size_of_offsets
    base = int.from_bytes(block[12:12 + o], "little")
    eof = int.from_bytes(block[12 + 2 * o:12 + 3 * o], "little")
    return Superblock(offset, version, block[FLAGS_OFFSET], body_len + 4, o, base, eof)


def _patched(path: Path, sb: Superblock, *, flags: int | None = None,
             eof_address: int | None = None) -> bytes:
    """The superblock's bytes with new flags and/or end-of-file address, and their checksum."""
    with path.open("rb") as fh:
        fh.seek(sb.offset)
        block = bytearray(fh.read(sb.size))
    if flags is not None:
        block[FLAGS_OFFSET] = flags
    if eof_address is not None:
        o = sb.size_of_offsets
        block[12 + 2 * o:12 + 3 * o] = eof_address.to_bytes(o, "little")
    block[-4:] = hashlittle(bytes(block[:-4])).to_bytes(4, "little")
    return bytes(block)


def _rewrite(path: Path, sb: Superblock, *, flags: int | None = None,
             eof_address: int | None = None) -> None:
    """Write new flags and/or end-of-file address into a v2/3 superblock, with its checksum."""
    block = _patched(path, sb, flags=flags, eof_address=eof_address)
    with path.open("r+b") as fh:
        fh.seek(sb.offset)
        fh.write(block)
        fh.flush()
        os.fsync(fh.fileno())


def cleared_view(path: str | os.PathLike) -> ClearedView:
    """A read-only file object of ``path`` as :func:`clear_status_flags` and
    :func:`fix_end_of_file` would leave it (flags 0, end of file = size), without writing a byte:
    h5py opens it (``h5py.File(view, "r")``) where it refuses the file itself."""
    path = Path(path)
    sb = read_superblock(path)
    if sb.version < 2:
        return ClearedView(path, sb.offset, b"")
    eof = path.stat().st_size - sb.base_address
    return ClearedView(path, sb.offset, _patched(path, sb, flags=0, eof_address=eof))


class ClearedView(io.RawIOBase):
    """The bytes of a file, with the superblock replaced by a patched copy (read-only)."""

    def __init__(self, path: Path, offset: int, head: bytes) -> None:
        super().__init__()
        self._fh = path.open("rb")
        self._offset, self._head = offset, head
        self._pos = 0

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, pos: int, whence: int = io.SEEK_SET) -> int:
        if whence == io.SEEK_END:
            pos += os.fstat(self._fh.fileno()).st_size
        elif whence == io.SEEK_CUR:
            pos += self._pos
        self._pos = pos
        return pos

    def tell(self) -> int:
        return self._pos

    def readinto(self, buffer) -> int:
        self._fh.seek(self._pos)
        n = self._fh.readinto(buffer)
        lo, hi = max(self._pos, self._offset), min(self._pos + n, self._offset + len(self._head))
        if lo < hi:   # overlay the patched superblock
            view = memoryview(buffer)
            view[lo - self._pos:hi - self._pos] = self._head[lo - self._offset:hi - self._offset]
        self._pos += n
        return n

    def close(self) -> None:
        self._fh.close()
        super().close()


def clear_status_flags(path: str | os.PathLike) -> int:
    """Clear the superblock status flags of ``path`` in place; return the flags it had.

    Returns 0 (and writes nothing) when no flags were set or the superblock is version 0/1.
    Only call this on a file no process has open for writing.
    """
    path = Path(path)
    sb = read_superblock(path)
    if sb.version < 2 or sb.status_flags == 0:
        return 0
    _rewrite(path, sb, flags=0)
    return sb.status_flags


def fix_end_of_file(path: str | os.PathLike) -> tuple[int, int] | None:
    """Make the stored end-of-file address of a crashed file agree with its size.

    Returns ``(stored end, actual size)`` when they differed, else None. Two cases:

    - stored end beyond the size: the writer died (or the disk filled) while extending the file,
      and HDF5 refuses it as "truncated". The file is extended with a hole (zeros, no disk space
      on most file systems) up to the stored end; where even that is refused (a file-size
      limit), the stored end is lowered to the size instead.
    - stored end before the size: the writer died after writing new objects but before the
      superblock learnt of them ("len not positive after adjustment for EOA"); the stored end is
      raised to the size (what ``h5clear --increment=0`` does).

    Only for crashed files -- never for a file that was cut short.
    """
    path = Path(path)
    sb = read_superblock(path)
    if sb.version < 2:
        return None
    stored_end = sb.base_address + sb.eof_address
    actual = path.stat().st_size
    if stored_end == actual:
        return None
    if stored_end > actual:
        try:
            os.truncate(path, stored_end)
            return stored_end, actual
        except OSError:
            pass
    _rewrite(path, sb, eof_address=actual - sb.base_address)
    return stored_end, actual
