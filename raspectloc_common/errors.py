"""Exception hierarchy.

Every error the project raises on purpose derives from ``RaSpectLocError``. At a CLI or service
entry point such an error is printed as one line and the process exits with ``exit_status``
(2 = bad input, 1 = runtime fault). Invalid arguments to numeric functions raise plain
``ValueError`` naming the argument; ``ConfigError`` and ``CodecError`` are also ``ValueError``s
so callers that only know the numeric convention still catch them.
"""


class RaSpectLocError(Exception):
    """Root of all RaSpectLoc errors. ``exit_status`` is what a CLI exits with."""

    exit_status = 2


class ConfigError(RaSpectLocError, ValueError):
    """A configuration file, field or value is wrong (names the file, field and value)."""


class MapError(RaSpectLocError):
    """A material map folder is missing files or holds inconsistent data."""


class TrajectoryError(RaSpectLocError):
    """A trajectory file cannot be read or is not usable (empty, unsorted, outside the map)."""


class CodecError(RaSpectLocError, ValueError):
    """A payload failed to encode, decode or validate."""


class DriverError(RaSpectLocError):
    """A device driver failed at run time (serial line, instrument, timeout)."""

    exit_status = 1
