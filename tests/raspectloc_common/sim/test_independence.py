"""The simulator and the worlds import nothing of the filter (raspectloc_common.mcl).

Static: every module's imports (top level and inside functions, absolute and relative) are
read with ast. Dynamic: a fresh interpreter imports every module of the package and must not
have loaded any ``raspectloc_common.mcl`` module along the way (which also catches imports
through a third module).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

import raspectloc_common

ROOT = Path(raspectloc_common.__file__).parent
PACKAGES = ("raspectloc_common.sim", "raspectloc_common.world")
FORBIDDEN = "raspectloc_common.mcl"


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _package_of(path: Path) -> str:
    """The package a relative import in ``path`` is resolved against."""
    name = _module_name(path)
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def _imports(source: str, package: str) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in ``source``, relative ones resolved
    against ``package``; ``from a import b`` yields both ``a`` and ``a.b``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join([*anchor, base] if base else anchor)
            found.append((node.lineno, base))
            found += [(node.lineno, f"{base}.{alias.name}") for alias in node.names]
    return found


def _forbidden(name: str) -> bool:
    return name == FORBIDDEN or name.startswith(FORBIDDEN + ".")


def _sources(package: str) -> list[Path]:
    folder = ROOT.parent.joinpath(*package.split("."))
    return sorted(folder.rglob("*.py"))


@pytest.mark.parametrize("package", PACKAGES)
def test_no_module_imports_the_filter(package):
    sources = _sources(package)
    assert sources, f"no modules found under {package}"
    bad = [
        f"{path.relative_to(ROOT.parent)}:{line}: {name}"
        for path in sources
        for line, name in _imports(path.read_text(encoding="utf-8"), _package_of(path))
        if _forbidden(name)
    ]
    assert not bad, "imports of the filter:\n" + "\n".join(bad)


def test_the_static_check_sees_relative_and_nested_imports():
    source = (
        "import numpy\n"
        "def f():\n"
        "    from ..mcl import motion\n"
        "    from .. import mcl\n"
        "    import raspectloc_common.mcl.motion as m\n"
        "from .route import waypoint_route\n"
    )
    names = [name for _, name in _imports(source, "raspectloc_common.sim")]
    flagged = sorted({n for n in names if _forbidden(n)})
    assert flagged == ["raspectloc_common.mcl", "raspectloc_common.mcl.motion"]
    assert "raspectloc_common.sim.route" in names and "numpy" in names
    assert not _forbidden("raspectloc_common.mclx") and not _forbidden("numpy")
    assert _package_of(ROOT / "sim" / "odometry.py") == "raspectloc_common.sim"
    assert _package_of(ROOT / "sim" / "__init__.py") == "raspectloc_common.sim"


_DYNAMIC = """
import importlib, json, pkgutil, sys
loaded, failed = [], {}
for package in %r:
    pkg = importlib.import_module(package)
    names = [package] + [m.name for m in pkgutil.walk_packages(pkg.__path__, package + ".")]
    for name in names:
        try:
            importlib.import_module(name)
            loaded.append(name)
        except Exception as err:
            failed[name] = repr(err)
mcl = sorted(m for m in sys.modules if m == %r or m.startswith(%r + "."))
print(json.dumps({"loaded": loaded, "failed": failed, "mcl": mcl}))
"""


def test_importing_every_module_loads_no_filter_module():
    code = _DYNAMIC % (PACKAGES, FORBIDDEN, FORBIDDEN)
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert "raspectloc_common.sim.odometry" in report["loaded"]
    assert "raspectloc_common.sim.wheel_odometry" in report["loaded"]
    assert "raspectloc_common.world" in report["loaded"]
    # A module that does not import at all is a bug of its own, but not this test's subject:
    # it is reported, and every module that did import is checked.
    assert report["mcl"] == [], (
        f"filter modules loaded by the simulator: {report['mcl']} "
        f"(modules that failed to import: {report['failed']})"
    )
