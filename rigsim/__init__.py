"""The rig's physics and the software rig built on it.

``rigsim`` imports numpy and scipy (cantools in ``gateway.py``) and nothing else of the
project: ``daq``, ``analysis`` and ``rig`` build on it, never the other way round.
"""
from rigsim.errors import RigError
from rigsim.version import SOFTWARE, __version__

__all__ = ["RigError", "SOFTWARE", "__version__", "Rig"]


def __getattr__(name: str):
    # ``rigsim.Rig`` without importing scipy and the physics at ``import rigsim``
    if name == "Rig":
        from rigsim.rig import Rig
        return Rig
    raise AttributeError(f"module 'rigsim' has no attribute {name!r}")
