"""The package as a user installs it (issue 18): a wheel, a fresh virtual environment, an empty
folder.

One module-scoped build: the sources (pyproject.toml, README.md, the two packages and the
repository's deploy/ and maps/ the embedded links point to) are copied to a temporary folder,
so the build never writes into the checkout, and ``pip wheel`` builds the wheel there. Each
test installs it (``--no-deps``) into a fresh venv of the base interpreter and runs the venv's
``raspectloc`` entry point from an empty temporary folder.

To stay fast and offline the venvs borrow the dev venv's third-party packages through a .pth
line (the dev venv's own .pth files, among them the editable install's finder, are not run,
so ``raspectloc_common`` and ``services`` come from the wheel only: checked). The base-install
venv also gets a meta-path blocker making the optional packages (``services.cli.EXTRAS``)
unimportable, as on the robot's board. The checkout's numba cache is copied next to the
installed kernels (with the sources' mtimes, which numba's index checks), so the demo does not
spend a minute compiling them; without a warm cache the test still passes, only slower.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

from services.cli import EXTRAS

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "README.md", "raspectloc_common", "services", "deploy", "maps")

BLOCKER = '''"""Test-only: make the optional packages unimportable (a base install)."""
import sys
from importlib.abc import MetaPathFinder

BLOCKED = {blocked!r}


class _Blocker(MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
        return None


sys.meta_path.insert(0, _Blocker())
'''


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    src = tmp_path_factory.mktemp("src")
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "build", "dist")
    for name in SOURCES:
        path = REPO / name
        if path.is_dir():
            shutil.copytree(path, src / name, symlinks=True, ignore=ignore)
        else:
            shutil.copy2(path, src / name)
    dist = tmp_path_factory.mktemp("dist")
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist), str(src)],
        check=True, timeout=300,
    )  # fmt: skip
    (found,) = dist.glob("raspectloc-*.whl")
    return found


def _install(wheel: Path, where: Path, blocked: set[str] = frozenset()) -> Path:
    """A fresh venv at ``where`` with ``wheel`` installed; returns its bin folder."""
    venv.EnvBuilder(with_pip=False, symlinks=True).create(where)
    python = where / "bin" / "python"
    site = Path(
        subprocess.run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                       capture_output=True, text=True, check=True).stdout.strip()
    )  # fmt: skip
    (site / "zz_dev_packages.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    if blocked:
        (site / "_rsl_block_extras.py").write_text(BLOCKER.format(blocked=sorted(blocked)))
        (site / "00_rsl_block_extras.pth").write_text("import _rsl_block_extras\n")
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps",
         "--no-index", "-q", str(wheel)],
        check=True, timeout=300,
    )  # fmt: skip
    _seed_numba_cache(site)
    return where / "bin"


def _seed_numba_cache(site: Path) -> None:
    """Copy the checkout's numba cache beside the installed (identical) kernel sources."""
    for cached in (REPO / "raspectloc_common").rglob("__pycache__/*.nb[ic]"):
        rel = cached.relative_to(REPO)
        source = REPO / rel.parent.parent / (cached.name.split(".")[0] + ".py")
        installed = site / rel.parent.parent / source.name
        if not (source.is_file() and installed.is_file()):
            continue
        if source.read_bytes() != installed.read_bytes():
            continue  # edited since the wheel was built: let numba compile
        (site / rel.parent).mkdir(exist_ok=True)
        shutil.copy2(cached, site / rel)
        st = source.stat()
        os.utime(installed, ns=(st.st_atime_ns, st.st_mtime_ns))


def _run(bin_dir: Path, cwd: Path, *args: str, timeout: float = 300):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    return subprocess.run([str(bin_dir / "raspectloc"), *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)  # fmt: skip


def test_wheel_with_all_runs_the_demo_and_the_embedded_map_from_an_empty_folder(
    wheel: Path, tmp_path: Path
) -> None:
    bin_dir = _install(wheel, tmp_path / "venv")
    here = tmp_path / "empty"
    here.mkdir()
    where = subprocess.run(
        [bin_dir / "python", "-c", "import services.cli, raspectloc_common.embedded as e; "
         "print(services.cli.__file__); print(e.root())"],
        cwd=here, capture_output=True, text=True, check=True,
    ).stdout.split()  # fmt: skip
    assert all(Path(p).is_relative_to(tmp_path / "venv") for p in where), where
    embedded = Path(where[1])
    for folder, repo_folder in (("deploy", REPO / "deploy"), ("maps/hotel", REPO / "maps/hotel")):
        for f in (p for p in repo_folder.rglob("*") if p.is_file()):
            rel = f.relative_to(repo_folder)
            assert (embedded / folder / rel).read_bytes() == f.read_bytes(), f

    version = _run(bin_dir, here, "--version")
    assert version.returncode == 0 and version.stdout.strip() == "raspectloc 0.1.0"
    shown = _run(bin_dir, here, "map", "show", "maps/hotel")
    assert shown.returncode == 0, shown.stderr
    assert "800 x 300 cells" in shown.stdout and "painted wall" in shown.stdout
    plan = _run(bin_dir, here, "up", "sim", "--dry-run")
    assert plan.returncode == 0, plan.stderr
    assert f"workdir {here}" in plan.stdout and str(embedded / "maps" / "hotel") in plan.stdout

    demo = _run(bin_dir, here, "demo", "--duration", "10", "--out", "run", timeout=400)
    log = here / "run" / "supervisor.log"
    assert demo.returncode == 0, demo.stderr + (log.read_text() if log.is_file() else "")
    assert "ended in" in demo.stdout and "ATE" in demo.stdout
    assert (here / "run" / "recording.mcap").stat().st_size > 0
    assert sorted(p.name for p in here.iterdir()) == ["run"]  # wrote nothing else here


def test_base_install_names_the_extra_a_command_needs(wheel: Path, tmp_path: Path) -> None:
    bin_dir = _install(wheel, tmp_path / "venv", blocked=set(EXTRAS))
    here = tmp_path / "empty"
    here.mkdir()
    record = _run(bin_dir, here, "record", "out.mcap")
    assert record.returncode == 2
    assert record.stderr.strip().splitlines() == [
        "raspectloc record needs the 'all' extra: pip install 'raspectloc[all]' "
        "(no module named 'mcap')"
    ]
    demo = _run(bin_dir, here, "demo", "--duration", "1")
    assert demo.returncode == 2 and "needs the 'all' extra" in demo.stderr
    assert "Traceback" not in demo.stderr
    # what the robot's board runs works on the base install
    assert _run(bin_dir, here, "probe", "--help").returncode == 0
    assert _run(bin_dir, here, "up", "split", "--dry-run", "--host", "robot").returncode == 0
