"""The dated reliability report: run the fault-injection tests and write down their figures.

Every test marked ``reliability`` injects a fault (bad payloads, SIGKILL, hung services,
partitions, floods, clock faults, disk faults, intruders) and fills the ``reliability_figures``
fixture with what was injected, what survived and what was lost. This script runs exactly those
tests with ``RASPECTLOC_RELIABILITY_OUT`` set, so the fixture writes the figures as JSON lines,
then renders one section per test plus the outcome of each test (passed, failed, skipped and why).

    python benchmarks/reliability.py --report benchmarks/reports/2026-12-14-reliability.md

Takes about as long as the reliability tests (a few minutes on the 2-core machine).

``--soak REPORT.md`` adds the slopes table of a soak run's report (benchmarks/soak.py: an hour
is a benchmark, not a test).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from services.bench.report import Report, markdown_table, source_commit  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--report", type=Path, default=None, help="markdown report to write")
    parser.add_argument("-k", default=None, help="only tests matching this pytest -k expression")
    parser.add_argument("--soak", type=Path, default=None,
                        help="a benchmarks/soak.py report whose slopes to include")  # fmt: skip
    args = parser.parse_args()
    if args.soak is not None and not args.soak.is_file():
        parser.error(f"--soak: {args.soak} not found")
    report_path = args.report or (
        REPO / "benchmarks" / "reports" / f"{time.strftime('%Y-%m-%d')}-reliability.md"
    )
    with tempfile.TemporaryDirectory() as tmp:
        figures_file = Path(tmp) / "figures.jsonl"
        junit = Path(tmp) / "junit.xml"
        cmd = [sys.executable, "-m", "pytest", "-m", "reliability", "-q", "-p", "no:cacheprovider",
               f"--junitxml={junit}", "-o", "junit_family=xunit2"]  # fmt: skip
        if args.k:
            cmd += ["-k", args.k]
        env = dict(os.environ, RASPECTLOC_RELIABILITY_OUT=str(figures_file))
        source_commit()  # pin the code this run measures
        started = time.monotonic()
        status = subprocess.run(cmd, cwd=REPO, env=env, check=False).returncode
        elapsed = time.monotonic() - started
        outcomes = read_outcomes(junit) if junit.exists() else {}
        figures = read_figures(figures_file)
    command = " ".join(["python", "benchmarks/reliability.py", *sys.argv[1:]])
    report = render(command, outcomes, figures, elapsed)
    if args.soak is not None:
        report.add("Soak (benchmarks/soak.py)", soak_section(args.soak))
    report.write(report_path)
    print(f"wrote {report_path} (pytest exit status {status})")
    return 0 if status == 0 else 1


def read_outcomes(junit: Path) -> dict[str, tuple[str, str]]:
    """Test node id -> (outcome, message) from pytest's JUnit XML."""
    outcomes = {}
    for case in ET.parse(junit).getroot().iter("testcase"):
        path = case.get("classname", "").replace(".", "/")
        node = f"{path}.py::{case.get('name')}"
        outcome, message = "passed", ""
        for tag in ("failure", "error", "skipped"):
            child = case.find(tag)
            if child is not None:
                outcome = {"failure": "failed", "error": "error", "skipped": "skipped"}[tag]
                message = (child.get("message") or "").splitlines()[0][:200]
        outcomes[node] = (outcome, message)
    return outcomes


def read_figures(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def flatten(figures: dict, prefix: str = "") -> list[tuple[str, object]]:
    """Nested figure dicts as (dotted name, value) rows, in the order the test wrote them."""
    rows = []
    for key, value in figures.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            rows += flatten(value, name + ".")
        elif isinstance(value, float):
            rows.append((name, f"{value:.4g}"))
        else:
            rows.append((name, value))
    return rows


def render(command: str, outcomes: dict, figures: list[dict], elapsed: float) -> Report:
    report = Report("Reliability: injected faults and what survived", command)
    counts = {o: sum(1 for v, _ in outcomes.values() if v == o) for o in
              ("passed", "failed", "error", "skipped")}  # fmt: skip
    report.add("Summary", [
        f"- {len(outcomes)} reliability tests in {elapsed / 60:.1f} min: "
        + ", ".join(f"{n} {o}" for o, n in counts.items() if n),
        "- each section below is one test: the figures it recorded (only passing tests record)",
        "",
        *markdown_table(["test", "outcome", "note"],
                        [(node, o, m) for node, (o, m) in sorted(outcomes.items())]),
    ])  # fmt: skip
    for record in figures:
        rows = [(name, str(value).replace("|", "/")) for name, value in flatten(record["figures"])]
        report.add(f"`{record['test']}`", markdown_table(["figure", "value"], rows))
    return report


def soak_section(path: Path) -> list[str]:
    """A soak run's slopes: its report's own table, with where it comes from."""
    lines = path.read_text(encoding="utf-8").splitlines()
    try:
        first = lines.index("## Slopes (after the warm-up)") + 1
    except ValueError:
        raise SystemExit(f"--soak: {path} has no 'Slopes (after the warm-up)' section") from None
    last = next((i for i in range(first, len(lines)) if lines[i].startswith("## ")), len(lines))
    command = next((ln.strip() for ln in lines if "benchmarks/soak.py" in ln and "--" in ln), "")
    return [f"- from `{path.name}` (world = map, SIMULATED; `{command}`): what grows over the "
            "soak run", *lines[first:last]]


if __name__ == "__main__":
    sys.exit(main())
