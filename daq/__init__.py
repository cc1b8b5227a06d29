"""Acquisition: sources (drivers), the recorder, campaign plans and the session file.

``daq.store`` is the only module that knows HDF5 paths. ``daq`` imports ``rigsim`` in
``daq/sources/sim.py`` alone (and the shared exception base from ``rigsim.errors``).
"""
