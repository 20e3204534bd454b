"""Run the simulated demo on the embedded hotel map (global localisation, distributed services).

Not built yet: the distributed runtime (issue 4) provides it. This command says so and exits 1.
"""

from __future__ import annotations

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    del parser  # no options until the demo exists


def run(args: argparse.Namespace) -> int:
    del args
    print(
        "raspectloc demo: not built yet (it arrives with the distributed runtime, issue 4).",
        file=sys.stderr,
    )
    return 1
