"""Analysis: pure functions over arrays, dataclasses out; sessions are read through daq.store."""
