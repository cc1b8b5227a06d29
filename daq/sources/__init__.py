"""Data sources (drivers) behind one small protocol, chosen by name from a registry."""
