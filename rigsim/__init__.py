"""The rig's physics and the software rig built on it.

``rigsim`` imports numpy and scipy (cantools in ``gateway.py``) and nothing else of the
project: ``daq``, ``analysis`` and ``rig`` build on it, never the other way round.
"""
from rigsim.errors import RigError
from rigsim.version import SOFTWARE, __version__

__all__ = ["RigError", "SOFTWARE", "__version__"]
