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
    """A configuration file, field or value is wrong (names the file, field and value).

    ``key_path`` (mapping keys and list indices, e.g. ``("router", "listen", 0)``) is where the
    offending value sits relative to the mapping being read, and ``reason`` what is wrong with
    it, without the path; ``config.from_mapping`` sets both (``()`` and the whole text when not
    known), so a caller can place the error in its own file (``services/supervisor``).
    """

    def __init__(
        self, *args: object, key_path: tuple[str | int, ...] = (), reason: str | None = None
    ) -> None:
        super().__init__(*args)
        self.key_path = tuple(key_path)
        self.reason = str(self) if reason is None else reason


class MapError(RaSpectLocError):
    """A material map folder is missing files or holds inconsistent data."""


class TrajectoryError(RaSpectLocError):
    """A trajectory file cannot be read or is not usable (empty, unsorted, outside the map)."""


class CodecError(RaSpectLocError, ValueError):
    """A payload failed to encode, decode or validate."""


class DriverError(RaSpectLocError):
    """A device driver failed at run time (serial line, instrument, timeout)."""

    exit_status = 1
