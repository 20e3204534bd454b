"""What the writer and the reader of recordings share: the MCAP constants of this profile,
the errors, the message tuples a read yields and key-expression matching of topics."""

from __future__ import annotations

import fnmatch
from typing import NamedTuple

from raspectloc_common import messages as m
from raspectloc_common.errors import RaSpectLocError

MAGIC = b"\x89MCAP0\r\n"
PROFILE = "raspectloc"
MESSAGE_ENCODING = "msgpack"
MAX_RECORD_BYTES = 1 << 30  # far above any payload (ProbeScan.MAX_BYTES = 32 MiB) + chunking


class RecordingError(RaSpectLocError):
    """A recording cannot be read or written (names the file and what was recovered)."""


class DiskFullError(RecordingError):
    """Writing a recording failed with an OS error (no space, quota, I/O error)."""

    exit_status = 1


class RecordedMessage(NamedTuple):
    """One raw message of a recording. Times in ns; data = the payload bytes as recorded."""

    topic: str
    encoding: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


class DecodedMessage(NamedTuple):
    """One decoded message: topic (key suffix), log time [ns] and the validated message."""

    topic: str
    log_time_ns: int
    message: m.Message


def key_matches(pattern: str, topic: str) -> bool:
    """Zenoh-style match of a key expression against a topic: ``*`` = one chunk, ``**`` = any
    number of chunks (also none), other chunks may hold ``*`` as a wildcard within the chunk."""
    return _match(pattern.split("/"), topic.split("/"))


def _match(pat: list[str], parts: list[str]) -> bool:
    if not pat:
        return not parts
    if pat[0] == "**":
        plain = next((i for i, c in enumerate(parts) if c.startswith("@")), len(parts))
        return any(_match(pat[1:], parts[i:]) for i in range(plain + 1))
    if not parts or parts[0].startswith("@"):
        return False  # like Zenoh: wildcards never match '@' chunks
    return fnmatch.fnmatchcase(parts[0], pat[0]) and _match(pat[1:], parts[1:])
