"""A material map as one archive: what a recording attaches and what ``srv/map/get`` serves.

The archive is a tar of the map folder (``map.yaml`` and the files it names), the folder's
name as its top directory. The recorder attaches it to a recording as ``map.tar``
(``pack_map_folder``); ``raspectloc localise --recording`` and ``raspectloc replay
--serve-map`` read it back from there (``attached_map_archive``); a localiser with
``map_source: service`` gets it from whichever service answers ``srv/map/get`` (``MapReply``)
and loads it (``load_map_archive``).

Unpacking uses tarfile's ``data`` filter (Python's own guard for archives from elsewhere: no
absolute paths, no links out of the folder, no devices), into a temporary folder removed after
the map is loaded.
"""

from __future__ import annotations

import hashlib
import io
import tarfile
import tempfile
from pathlib import Path

from raspectloc_common.errors import MapError
from raspectloc_common.material_map import MaterialMap

__all__ = [
    "MAP_ATTACHMENT",
    "MAP_MEDIA_TYPE",
    "attached_map_archive",
    "load_map_archive",
    "pack_map_folder",
    "sha256_hex",
]

MAP_ATTACHMENT = "map.tar"
"""Name of the attachment a recording carries its map in."""
MAP_MEDIA_TYPE = "application/x-tar"


def pack_map_folder(folder: str | Path) -> bytes:
    """The tar archive of map folder ``folder`` (its name as the top directory)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise MapError(f"{folder}: not a folder")
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        tar.add(folder, arcname=folder.name)
    return buf.getvalue()


def attached_map_archive(path: str | Path) -> bytes | None:
    """The ``map.tar`` attachment of recording ``path`` (bytes), or None if it has none."""
    from raspectloc_common.recording import iter_records

    for record in iter_records(Path(path), chunks=False):
        if getattr(record, "name", None) == MAP_ATTACHMENT and hasattr(record, "media_type"):
            return bytes(record.data)
    return None


def load_map_archive(data: bytes, where: str) -> MaterialMap:
    """Load the map in archive ``data``; ``where`` names the archive in errors (``MapError``)."""
    with tempfile.TemporaryDirectory(prefix="rsl-map-") as tmp:
        try:
            with tarfile.open(fileobj=io.BytesIO(data)) as tar:
                tar.extractall(tmp, filter="data")
        except (tarfile.TarError, OSError) as err:
            raise MapError(f"{where}: cannot unpack: {err}") from err
        found = sorted(Path(tmp).rglob("map.yaml"), key=lambda p: len(p.parts))
        if not found:
            raise MapError(f"{where}: holds no map.yaml")
        try:
            return MaterialMap.load(found[0].parent)
        except MapError as err:
            raise MapError(f"{where}: {err}") from err


def sha256_hex(data: bytes) -> str:
    """The archive's SHA-256 (hex): what a MapReply carries so a client can check it."""
    return hashlib.sha256(data).hexdigest()
