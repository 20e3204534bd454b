"""Dated markdown reports shared by every ``raspectloc bench`` command.

A report starts with the command that regenerates it, then the environment (machine, software
versions), then the sections a benchmark adds. Numbers are summarised as a median with the
spread over seeds, because the machines here are shared and noisy.
"""

from __future__ import annotations

import datetime as dt
import functools
import json
import os
import platform
import shlex
import statistics
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# Distributions whose versions every report lists.
REPORTED_DISTRIBUTIONS = (
    "numpy",
    "scipy",
    "numba",
    "pybaselines",
    "eclipse-zenoh",
    "msgpack",
    "mcap",
)


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (or what ``platform`` knows)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def distribution_version(name: str) -> str:
    """Installed version of distribution ``name`` (e.g. "numba", "eclipse-zenoh")."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return "not installed"


@functools.cache
def source_commit() -> str:
    """The checkout's commit (with ``+changes`` when the tree differs), or ``unknown``.

    Asked once per process: each benchmark calls it when it starts, so a report names the code
    it ran, not a commit made while it ran.
    """
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"],
                              capture_output=True, text=True, timeout=10, check=True)  # fmt: skip
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=True)  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return "unknown (not a git checkout)"
    return head.stdout.strip() + (" +changes" if dirty.stdout.strip() else "")


def tree_commit(tree: Path) -> str:
    """The short commit of another checkout (a before/after benchmark's ``--trees``)."""
    import subprocess

    done = subprocess.run(["git", "-C", str(tree), "rev-parse", "--short=12", "HEAD"],
                          capture_output=True, text=True, check=False)  # fmt: skip
    return done.stdout.strip() or "unknown"


def tree_arguments(
    description: str, repo: Path, repeats: int, repeats_help: str, marker: str
) -> Any:
    """Parsed ``--trees`` (checkouts whose code runs, default ``repo``), ``--repeats`` and
    ``--report`` of a benchmark that alternates trees run by run; a tree without the file
    ``marker`` (relative to it) is refused."""
    import argparse

    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--trees", type=Path, nargs="+", default=[repo],
                    help="checkouts whose code runs (default: this one)")  # fmt: skip
    ap.add_argument("--repeats", type=int, default=repeats, help=repeats_help)
    ap.add_argument("--report", type=Path, default=None)
    args = ap.parse_args()
    for tree in args.trees:
        if not (tree / marker).is_file():
            ap.error(f"--trees: {tree} is not a raspectloc checkout (no {marker})")
    if args.repeats < 1:
        ap.error(f"--repeats: must be >= 1, got {args.repeats}")
    return args


def command_line(argv: Sequence[str] | None = None) -> str:
    """The command that regenerates a report: ``raspectloc`` plus the arguments given."""
    args = sys.argv[1:] if argv is None else list(argv)
    return shlex.join(["raspectloc", *args])


def environment_lines() -> list[str]:
    """Markdown bullet lines naming the machine and the software versions."""
    from raspectloc_common import __version__

    versions = ", ".join(f"{n} {distribution_version(n)}" for n in REPORTED_DISTRIBUTIONS)
    return [
        f"- commit: {source_commit()}",
        f"- machine: {cpu_model()} ({os.cpu_count()} cores), {platform.platform()}",
        f"- python {platform.python_version()}, raspectloc {__version__}, {versions}",
        f"- OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}",
    ]


def markdown_table(headers: Sequence[str], rows: Iterable[Sequence[object]]) -> list[str]:
    """A markdown table as lines; cells are written with ``str``."""
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for row in rows:
        if len(row) != len(headers):
            raise ValueError(f"row {list(row)!r} has {len(row)} cells, expected {len(headers)}")
        lines.append("| " + " | ".join(str(c) for c in row) + " |")
    return lines


def median_spread(values: Sequence[float], digits: int = 3) -> str:
    """``median (min-max)`` of ``values``; ``-`` when empty; just the value for one."""
    if not values:
        return "-"
    med = statistics.median(values)
    if len(values) == 1:
        return f"{med:.{digits}f}"
    return f"{med:.{digits}f} ({min(values):.{digits}f}-{max(values):.{digits}f})"


@dataclass
class Report:
    """A dated benchmark report built section by section, then written to markdown."""

    title: str
    command: str
    sections: list[tuple[str, list[str]]] = field(default_factory=list)
    date: dt.date = field(default_factory=dt.date.today)

    def add(self, heading: str, lines: Iterable[str]) -> None:
        self.sections.append((heading, list(lines)))

    def render(self) -> str:
        out = [f"# {self.title} ({self.date.isoformat()})", "", "Generated by:", ""]
        out += ["    " + self.command, "", "## Environment", "", *environment_lines(), ""]
        for heading, lines in self.sections:
            out += [f"## {heading}", "", *lines, ""]
        return "\n".join(out)

    def write(self, path: Path) -> Path:
        """Write the report (creating the folder) and return its path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(self.render(), encoding="utf-8")
        os.replace(tmp, path)
        return path


@dataclass(frozen=True)
class RunFiles:
    """A long benchmark's outputs: the report, its raw results (JSON lines, written at the end)
    and ``partial``, where rows are appended as jobs finish so a run that dies keeps them."""

    report: Path
    raw: Path
    partial: Path

    @classmethod
    def start(cls, report: Path) -> RunFiles:
        """Outputs next to ``report`` (its folder made, a stale partial file removed)."""
        raw = report.with_suffix(".jsonl")
        files = cls(report, raw, raw.with_name(raw.name + ".partial"))
        raw.parent.mkdir(parents=True, exist_ok=True)
        files.partial.unlink(missing_ok=True)
        return files

    @classmethod
    def for_run(cls, args: Any, topic: str, options: Sequence[str]) -> tuple[RunFiles, str]:
        """The outputs of ``raspectloc bench <topic>`` and the command that regenerates them:
        pins the code measured (``source_commit``), sets ``args.report`` to its default when
        not given (``default_report_path(topic)``), then ``start``."""
        source_commit()
        args.report = Path(args.report or default_report_path(topic))
        return cls.start(args.report), command_from_args(["bench", topic], args, options)

    def finish(self, rows: Iterable[object], default: Any = None) -> None:
        """Write every row to ``raw`` (``default`` as for json.dumps) and drop ``partial``."""
        self.raw.write_text("".join(json.dumps(r, default=default) + "\n" for r in rows),
                            encoding="utf-8")  # fmt: skip
        self.partial.unlink(missing_ok=True)


def default_report_path(topic: str, folder: Path = Path("benchmarks/reports")) -> Path:
    """``benchmarks/reports/<today>-<topic>.md``."""
    return Path(folder) / f"{dt.date.today().isoformat()}-{topic}.md"


def command_from_args(words: Sequence[str], args: object, options: Sequence[str]) -> str:
    """The full command behind ``args``: ``raspectloc`` + ``words`` + every option in ``options``.

    Each option is written with its effective value (defaults included), so the command still
    regenerates the report when a default changes. ``options`` are argparse ``dest`` names;
    ``--dest-name`` is the flag. A list value is written as several words, True as a bare flag,
    False and None not at all.
    """
    out = ["raspectloc", *words]
    for dest in options:
        value = getattr(args, dest)
        flag = "--" + dest.replace("_", "-")
        if value is None or value is False or (isinstance(value, list | tuple) and not value):
            continue
        if value is True:
            out.append(flag)
        elif isinstance(value, list | tuple):
            out += [flag, *(str(v) for v in value)]
        else:
            out += [flag, str(value)]
    return shlex.join(out)
