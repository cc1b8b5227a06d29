"""The installed distribution's version, written into every file the project produces."""
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("bearing-rig")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"

SOFTWARE = f"bearing-rig {__version__}"
