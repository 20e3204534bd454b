"""The defaults shipped inside the package: the deployments and the hotel map.

Package data, read through ``importlib.resources``::

    raspectloc_common/embedded/
        deploy      -> ../../deploy          the deployments (sim, split, replay, secure)
        maps/hotel  -> ../../../maps/hotel   the embedded hotel map

Both are symbolic links to the repository's ``deploy/`` and ``maps/hotel``, the one source of
truth (edit those). setuptools follows the links when it builds an sdist or a wheel
(``[tool.setuptools.package-data]`` in pyproject.toml), so an installed package holds real
copies; ``tests/test_packaging.py`` builds a wheel, installs it and checks they are
byte-identical to the repository's files.

An embedded entry is named by its path in the repository (``maps/hotel``, ``deploy/sim.yaml``),
a deployment also by its bare name (``sim``). ``locate`` resolves a path a user gave: a path
that exists (relative to ``base``, default the current folder) is that path; otherwise a
relative path naming an embedded entry is the package's copy. So ``maps/hotel`` is the
checkout's own folder when a command runs in the repository's root, and the packaged copy
anywhere else.
"""

from __future__ import annotations

import os
from importlib.resources import files
from pathlib import Path

from raspectloc_common.errors import ConfigError

__all__ = ["deployment", "deployments", "locate", "root"]

DEPLOY = "deploy"
"""Folder of the shipped deployments (``deploy/<name>.yaml``) inside ``root()``."""


def root() -> Path:
    """Folder holding the embedded files (inside the installed package)."""
    ref = files(__name__)
    if not isinstance(ref, Path):  # e.g. imported from a zip file
        raise ConfigError(
            f"{ref}: the embedded maps and deployments need the package installed as files, "
            "not zipped (pip install raspectloc)"
        )
    return ref


def locate(path: str | Path, base: Path | None = None) -> Path:
    """``path`` (joined to ``base`` if relative), or the embedded entry it names.

    The path itself wins when it exists; a relative path that does not exist but names an
    embedded entry (``maps/hotel``) gives the package's copy, resolved. Anything else comes
    back joined to ``base`` (unchanged when ``base`` is None), for the caller to report.
    """
    p = Path(path).expanduser()
    here = p if base is None else base / p
    if here.exists() or p.is_absolute() or not p.parts:
        return here
    packaged = root() / p
    return packaged.resolve() if packaged.exists() else here


def deployments() -> list[str]:
    """Names of the shipped deployments (``raspectloc up NAME``), sorted."""
    return sorted(f.stem for f in (root() / DEPLOY).glob("*.yaml"))


def deployment(name: str | Path, base: Path | None = None) -> Path:
    """Deployment file ``name``: a file (see ``locate``), or a shipped deployment's bare name.

    ``sim`` is ``deploy/sim.yaml`` of the package unless a file ``sim`` exists. A name that is
    neither raises ``ConfigError`` listing the shipped deployments.
    """
    found = locate(name, base)
    if found.is_file():
        return found
    text = str(name)
    if os.sep not in text and "/" not in text and not text.endswith((".yaml", ".yml")):
        shipped = root() / DEPLOY / f"{text}.yaml"
        if shipped.is_file():
            return shipped.resolve()
    raise ConfigError(
        f"{name}: no such deployment file, and not a shipped deployment "
        f"(one of: {', '.join(deployments())})"
    )
