"""daq.superblock: lookup3 against its published vectors, clearing the flags of a live file."""
from __future__ import annotations

import shutil

import h5py
import numpy as np
import pytest

from daq import superblock
from daq.superblock import clear_status_flags, fix_end_of_file, hashlittle, read_superblock
from rigsim.errors import BadFileError


def test_lookup3_published_vectors():
    # lookup3.c's driver5(): the empty string and "Four score and seven years ago"
    assert hashlittle(b"", 0) == 0xDEADBEEF
    assert hashlittle(b"", 0xDEADBEEF) == 0xBD5B7DDE
    assert hashlittle(b"Four score and seven years ago", 0) == 0x17770551
    assert hashlittle(b"Four score and seven years ago", 1) == 0xCD628161


def test_lookup3_matches_the_checksum_hdf5_wrote(tmp_path):
    path = tmp_path / "f.h5"
    with h5py.File(path, "w", libver="latest") as f:
        f["x"] = np.arange(10)
    raw = path.read_bytes()
    sb = read_superblock(path)          # verifies the stored checksum with hashlittle
    assert sb.version == 3 and sb.status_flags == 0 and sb.size == 48
    assert hashlittle(raw[:44]) == int.from_bytes(raw[44:48], "little")


@pytest.fixture
def live_copy(tmp_path):
    """A byte copy of a file while a SWMR writer has it open: what a killed writer leaves."""
    path, copy = tmp_path / "live.h5", tmp_path / "crashed.h5"
    f = h5py.File(path, "w", libver="latest")
    ds = f.create_dataset("x", shape=(0,), maxshape=(None,), dtype="f8", chunks=(64,))
    f.swmr_mode = True
    ds.resize((100,))
    ds[:] = np.arange(100.0)
    f.flush()
    shutil.copy(path, copy)
    f.close()
    return copy


def test_clearing_the_flags_makes_a_crashed_file_open(live_copy):
    assert read_superblock(live_copy).status_flags == 0x05   # write + SWMR write
    with pytest.raises(OSError, match="already open for write"):
        h5py.File(live_copy, "r")
    assert clear_status_flags(live_copy) == 0x05
    assert read_superblock(live_copy).status_flags == 0       # and the checksum is right
    with h5py.File(live_copy, "r") as f:
        np.testing.assert_array_equal(f["x"][()], np.arange(100.0))
    assert clear_status_flags(live_copy) == 0                 # nothing to do the second time


def test_end_of_file_made_to_agree(live_copy):
    sb = read_superblock(live_copy)
    size = live_copy.stat().st_size
    superblock._rewrite(live_copy, sb, eof_address=size + 4096)   # stored end beyond the size
    assert fix_end_of_file(live_copy) == (size + 4096, size)
    assert live_copy.stat().st_size == size + 4096                 # extended with a hole
    sb = read_superblock(live_copy)
    superblock._rewrite(live_copy, sb, eof_address=size)          # stored end before the size
    assert fix_end_of_file(live_copy) == (size, size + 4096)
    assert read_superblock(live_copy).eof_address == size + 4096
    assert fix_end_of_file(live_copy) is None
    clear_status_flags(live_copy)
    with h5py.File(live_copy, "r") as f:
        assert f["x"].shape == (100,)


def test_damaged_superblock_is_refused(live_copy, tmp_path):
    raw = bytearray(live_copy.read_bytes())
    raw[20] ^= 0xFF                                           # inside the checksummed bytes
    live_copy.write_bytes(bytes(raw))
    with pytest.raises(BadFileError, match="checksum mismatch"):
        clear_status_flags(live_copy)
    text = tmp_path / "t.txt"
    text.write_text("hello")
    with pytest.raises(BadFileError, match="not an HDF5 file"):
        read_superblock(text)
