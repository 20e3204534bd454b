"""The ``raspectloc`` command: a dispatcher over subcommand modules.

Subcommand modules are imported only when chosen, so ``raspectloc probe ...`` on a small board
never imports what the localiser host needs (scipy, rerun). Each module provides
``add_arguments(parser)`` and ``run(args) -> int``. A command that needs a package of an
extra the install lacks ends with one line naming the extra (``EXTRAS``), exit status 2.
"""

from __future__ import annotations

import os

# The filter's matrix products are small (hundreds x hundreds); OpenBLAS's worker threads cost
# more than they give on a shared 2-core machine (benchmarks/reports/2026-12-14-similarity.md:
# 8 ms instead of 0.7 ms). Set before numpy is first imported; an explicit setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import importlib  # noqa: E402
import logging  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from raspectloc_common import __version__  # noqa: E402
from raspectloc_common.errors import RaSpectLocError  # noqa: E402

# name -> (module, one-line help). Order is the order shown in --help.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("services.tools.demo_cli", "run the simulated demo on the embedded hotel map"),
    "up": ("services.supervisor.cli", "run a deployment (router, services, restarts, logs)"),
    "bench": ("services.bench.cli", "rerun the benchmark reports (accuracy, global, speed)"),
    "status": (
        "services.tools.status_cli",
        "ask a running localiser for its state, pose and counters",
    ),
    "certs": (
        "services.tools.certs_cli",
        "make a CA and certificates for a secure (TLS) deployment",
    ),
    "map": ("services.tools.map_cli", "import, inspect, query and generate material maps"),
    "library": ("services.tools.library_cli", "the spectral library: import, record, show, check"),
    "world": (
        "services.tools.world_cli",
        "make simulated worlds that differ from the map (Gazebo import, perturb, diff)",
    ),
    "fleet": (
        "services.tools.fleet_cli",
        "generate a fleet deployment: N simulated robots behind one router",
    ),
    "eval": ("services.tools.eval_cli", "ATE and RPE of an estimated trajectory against the truth"),
    "localise": (
        "services.tools.localise_cli",
        "run the localiser offline over a simulated scenario or a recording",
    ),
    "probe": (
        "services.probe.cli",
        "the Raman probe service (sim or serial driver), publishes probe scans",
    ),
    "probe-emulator": (
        "services.probe.emulator_cli",
        "an emulated serial Raman head on a pseudo-terminal (for the serial driver)",
    ),
    "odometry": (
        "services.odometry.cli",
        "the odometry service (sim route or TUM replay), publishes odometry, truth and clock",
    ),
    "record": ("services.recorder.cli", "record bus traffic to an MCAP file"),
    "recorder": ("services.recorder.cli", "the recorder service (--config FILE --name NAME)"),
    "replay": ("services.replay.cli", "republish an MCAP recording with its original timing"),
    "info": ("services.tools.info_cli", "summarise, check and recover MCAP recordings"),
    "export": (
        "services.tools.export_cli",
        "export a recording to other formats (rosbag2 for ROS 2 tools)",
    ),
    "localiser": ("services.localiser.cli", "run the localiser service (the filter behind Zenoh)"),
    "viewer": ("services.viewer.cli", "log the localiser's bus traffic to rerun (.rrd or live)"),
}


EXTRAS: dict[str, str] = {
    "scipy": "all", "pybaselines": "all", "numba": "all", "mcap": "all",
    "zstandard": "all", "rerun": "all", "rich": "all", "serial": "probe",
    "matplotlib": "bench", "cryptography": "secure", "evo": "dev", "rosbags": "all",
    "seabreeze": "seabreeze", "usb": "seabreeze", "wasatch": "wasatch",
    "dynamixel_sdk": "stage", "gpiod": "gpio", "jcamp": "mapping",
}  # fmt: skip
"""Import name of an optional dependency -> the extra of pyproject.toml that installs it
(a test checks this against pyproject.toml)."""


def version() -> str:
    """``raspectloc X.Y.Z``, plus the commit (and ``-dirty``) when run from a git checkout."""
    text = f"raspectloc {__version__}"
    repo = Path(__file__).resolve().parents[1]
    if not (repo / ".git").exists():
        return text  # an installed package

    def git(*args: str) -> str:
        done = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True,
                              timeout=5, check=True)  # fmt: skip
        return done.stdout.strip()

    try:
        commit = git("rev-parse", "--short=12", "HEAD")
        dirty = "-dirty" if git("status", "--porcelain", "--untracked-files=no") else ""
    except (OSError, subprocess.SubprocessError):
        return text  # no git, or not a repository after all
    return f"{text} (commit {commit}{dirty}, checkout {repo})"


class _VersionAction(argparse.Action):
    """--version: print ``version()`` (git is asked only when the flag is given)."""

    def __init__(self, option_strings: list[str], dest: str, **kwargs: object) -> None:
        super().__init__(option_strings, dest, nargs=0, help="show the version and exit")

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        print(version())
        parser.exit()


def missing_extra(err: ModuleNotFoundError) -> str | None:
    """The extra that installs the module ``err`` could not import, or None if not ours."""
    return EXTRAS.get((err.name or "").partition(".")[0])


def _top_parser() -> argparse.ArgumentParser:
    width = max(len(name) for name in COMMANDS)
    lines = [f"  {name:<{width}}  {help_}" for name, (_, help_) in COMMANDS.items()]
    parser = argparse.ArgumentParser(
        prog="raspectloc",
        description="RaSpectLoc: material-aware robot localisation from Raman spectra.",
        epilog="commands:\n"
        + "\n".join(lines)
        + "\n\nRun 'raspectloc COMMAND --help' for a command's options.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action=_VersionAction)
    parser.add_argument("command", nargs="?", help="one of: " + ", ".join(COMMANDS))
    return parser


def build_parser(name: str) -> tuple[argparse.ArgumentParser, object]:
    """Parser and module of subcommand ``name``."""
    module_name, help_ = COMMANDS[name]
    module = importlib.import_module(module_name)
    parser = argparse.ArgumentParser(
        prog=f"raspectloc {name}",
        description=(module.__doc__ or help_).strip(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    module.add_arguments(parser)
    return parser, module


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0].startswith("-") or argv[0] not in COMMANDS:
        parser = _top_parser()
        if argv and not argv[0].startswith("-"):
            parser.print_usage(sys.stderr)
            print(
                f"raspectloc: error: unknown command {argv[0]!r} (choose from {', '.join(COMMANDS)})",
                file=sys.stderr,
            )
            return 2
        parser.parse_args(argv)
        parser.print_help()
        return 0
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        parser, module = build_parser(argv[0])
        args = parser.parse_args(argv[1:])
        return int(module.run(args) or 0)
    except ModuleNotFoundError as err:
        extra = missing_extra(err)
        if extra is None:
            raise
        print(
            f"raspectloc {argv[0]} needs the {extra!r} extra: pip install 'raspectloc[{extra}]'"
            f" (no module named {err.name!r})",
            file=sys.stderr,
        )
        return 2
    except BrokenPipeError:
        # Output piped into e.g. `head`: not an error of ours; silence the flush at exit.
        sys.stderr.close()
        return 0
    except RaSpectLocError as err:
        print(f"raspectloc {argv[0]}: error: {err}", file=sys.stderr)
        return err.exit_status
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
