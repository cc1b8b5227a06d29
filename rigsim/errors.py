"""The project's one exception base.

It lives in ``rigsim`` because every other package may import ``rigsim`` and ``rigsim`` may
import none of them. Messages are written for the person at the rig: they say what is wrong and
where (a file, a key, a device), in one line. The CLI prints ``error: <message>`` and exits 2.
"""


class RigError(Exception):
    """A problem the user can act on: bad input, bad configuration, an unreachable device."""


class BadFileError(RigError):
    """A file that is missing, unreadable, or not what it claims to be (session, plan, rig)."""


class ConfigError(RigError):
    """A configuration (rig description, plan, geometry, option) with a wrong or missing value."""


class GeometryError(ConfigError):
    """A bearing or shaft geometry that cannot exist."""


class DriverError(RigError):
    """A data source or device that cannot be reached, is not installed, or failed."""


class ConvergenceError(RigError):
    """A numerical solution that did not converge where a result was required."""


class AnalysisError(RigError):
    """Data from which the requested quantity cannot be computed at all."""
