"""Shared fixtures.

The paper's dataset lives beside the checkout at ``../shared/datasets/cvssp-ba00`` (CI has it; a
user's clone does not). ``RASPECTLOC_DATASET`` overrides the location. Tests that need it take
the ``cvssp_dataset`` fixture and are skipped, saying why, when it is absent.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# One thread for the compiled kernels, in this process and in every service a test starts (the
# environment is inherited): tests check results, never speed, and two cores shared by the
# test and its services are better not oversubscribed. Set before numba is first imported.
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

REPO_ROOT = Path(__file__).resolve().parents[1]


def dataset_path() -> Path:
    env = os.environ.get("RASPECTLOC_DATASET")
    if env:
        return Path(env)
    return REPO_ROOT.parent / "shared" / "datasets" / "cvssp-ba00"


@pytest.fixture(scope="session")
def cvssp_dataset() -> Path:
    path = dataset_path()
    if not (path / "map" / "BA00_6.yaml").is_file():
        pytest.skip(f"CVSSP dataset not found at {path} (set RASPECTLOC_DATASET to its folder)")
    return path


@pytest.fixture
def reliability_figures(request):
    """A dict a fault-injection test fills with its figures (what was injected, what survived,
    what was lost). With ``RASPECTLOC_RELIABILITY_OUT`` set, the figures are appended to that
    JSON-lines file when the test passes; ``benchmarks/reliability.py`` runs the fault tests that
    way and writes the dated reliability report from them."""
    figures: dict = {}
    yield figures
    out = os.environ.get("RASPECTLOC_RELIABILITY_OUT")
    if out and figures:
        import json

        record = {"test": request.node.nodeid, "figures": figures}
        with open(out, "a", encoding="utf-8") as f:
            f.write(json.dumps(record, default=str) + "\n")
