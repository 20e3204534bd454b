"""Speed work keeps what the filter computes: seeded estimates against golden poses.

tests/fixtures/semantics/golden-poses.json holds the estimates of five short seeded runs on the
hotel map (make_golden.py there says which and how it was made, with the commit before issue
16's compiled kernels); every estimate of a rerun must lie within 1 mm and 0.001 rad of its
golden pose, and there must be as many.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from raspectloc_common.geometry import wrap_angle

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "semantics"
GOLDEN = json.loads((FIXTURES / "golden-poses.json").read_text(encoding="utf-8"))


def _maker():
    spec = importlib.util.spec_from_file_location("make_golden", FIXTURES / "make_golden.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("case", sorted(GOLDEN["cases"]))
def test_seeded_estimates_match_the_golden_poses(case):
    golden = np.array(GOLDEN["cases"][case])
    poses = _maker().run_case(case)
    assert poses.shape == golden.shape, case
    position = np.hypot(*(poses[:, :2] - golden[:, :2]).T)
    heading = np.abs(wrap_angle(poses[:, 2] - golden[:, 2]))
    assert position.max() <= 1e-3, (case, int(position.argmax()), float(position.max()))
    assert heading.max() <= 1e-3, (case, int(heading.argmax()), float(heading.max()))


def test_the_golden_file_covers_every_case():
    assert sorted(GOLDEN["cases"]) == sorted(_maker().CASES)
    assert all(len(v) >= 20 for v in GOLDEN["cases"].values())
