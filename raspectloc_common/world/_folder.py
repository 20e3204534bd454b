"""World folders: a material-map folder plus ``world.yaml`` (provenance), written atomically.

``write_world(folder, world, meta)`` saves ``world`` (a ``MaterialMap``) with ``MaterialMap.save``
into a temporary sibling folder, adds ``world.yaml`` and the raw reference spectra of the map it
was made against (``raw_spectra``), then renames it into place, so a failed import or
perturbation leaves nothing behind. ``read_world_meta(folder)`` returns the ``world.yaml``
mapping, or None for a plain map folder (a map is a valid world: the self-consistent case).

``UNKNOWN`` is the material of world obstacles the map has no name for; ``with_unknown`` gives
a world library a column for it holding a foreign spectrum (one with no peak of the library's),
so a reading that hits such an obstacle carries a spectrum the filter has never seen.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from raspectloc_common.config import load_yaml
from raspectloc_common.errors import ConfigError, MapError
from raspectloc_common.material_map import Material, MaterialMap

__all__ = ["UNKNOWN", "UNKNOWN_COLOUR", "WORLD_YAML", "read_world_meta", "with_unknown", "write_world"]

WORLD_YAML = "world.yaml"
UNKNOWN = "unknown"
UNKNOWN_COLOUR = (128, 0, 128)
# Raw-spectra files a map folder may hold beside its library (raspectloc_common.raw_spectra).
_RAW_SPECTRA_ITEMS = ("raw_spectra.yaml", "raw_spectra")


def read_world_meta(folder: str | Path) -> dict[str, Any] | None:
    """``world.yaml`` of ``folder`` as a mapping, or None when it has none (a plain map)."""
    path = Path(folder) / WORLD_YAML
    if not path.is_file():
        return None
    try:
        data = load_yaml(path)
    except ConfigError as err:
        raise MapError(str(err)) from err
    if not isinstance(data, Mapping):
        raise MapError(f"{path}: expected a mapping, got {type(data).__name__}")
    return dict(data)


def write_world(
    folder: str | Path,
    world: MaterialMap,
    meta: Mapping[str, Any],
    map_folder: str | Path | None = None,
) -> Path:
    """Write ``world`` and ``meta`` (plain data) as a world folder; nothing is left on failure.

    ``map_folder``: the map the world was made against; its raw reference spectra (if any) are
    copied in, so the instrument simulator finds them in the world. An existing ``folder`` is
    replaced only once the new one is complete.
    """
    out = Path(folder)
    parent = out.parent if str(out.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=parent))
    except OSError as err:
        raise MapError(f"{out}: cannot write the world: {err.strerror or err}") from err
    try:
        world.save(tmp)
        text = "# World: what the simulator casts rays in (the filter never reads it)\n"
        text += yaml.safe_dump(_plain(dict(meta)), sort_keys=False, default_flow_style=None)
        (tmp / WORLD_YAML).write_text(text, encoding="utf-8")
        if map_folder is not None:
            for item in _RAW_SPECTRA_ITEMS:
                src = Path(map_folder) / item
                if src.is_dir():
                    shutil.copytree(src, tmp / item)
                elif src.is_file():
                    shutil.copy2(src, tmp / item)
        if out.exists():
            backup = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=parent))
            backup.rmdir()
            out.rename(backup)
            tmp.rename(out)
            shutil.rmtree(backup, ignore_errors=True)
        else:
            tmp.rename(out)
    except OSError as err:
        shutil.rmtree(tmp, ignore_errors=True)
        raise MapError(f"{out}: cannot write the world: {err.strerror or err}") from err
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def with_unknown(
    grid: MaterialMap, legend_id: np.ndarray, occupied: np.ndarray | None = None
) -> tuple[list[Material], np.ndarray, list[str], int]:
    """The legend and library of a world on ``grid``'s materials plus ``UNKNOWN``.

    Returns (materials, spectra (M + 1, n), spectrum_names, unknown legend index). The unknown
    column is a foreign spectrum: a synthetic one built from Raman peaks of materials absent
    from the library (``sim.clutter.clutter_spectra``), scaled like the library.
    """
    from raspectloc_common.sim.clutter import clutter_spectra

    materials = [m for m in grid.materials]
    names = list(grid.spectrum_names)
    spectra = np.array(grid.spectra, dtype=np.float64)
    for m in materials:
        if m.name == UNKNOWN:
            return materials, spectra, names, materials.index(m)
    foreign = clutter_spectra(grid.axis, grid.spectra)
    colours = {m.colour for m in materials}
    colour = UNKNOWN_COLOUR
    k = 0
    while colour in colours:  # deterministic fallback: step through purples
        k += 1
        colour = (128, 0, (128 + 17 * k) % 256)
    if foreign:
        name = UNKNOWN if UNKNOWN not in names else f"{UNKNOWN}_spectrum"
        spectra = np.vstack([spectra, next(iter(foreign.values()))[None, :]])
        names.append(name)
        materials.append(Material(UNKNOWN, colour, len(names) - 1))
    else:  # no foreign spectrum fits the axis: an obstacle without a spectrum
        materials.append(Material(UNKNOWN, colour, None))
    return materials, spectra, names, len(materials) - 1


def _plain(value: Any) -> Any:
    """numpy scalars and tuples to plain YAML-safe values, recursively."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    return value
