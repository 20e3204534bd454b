"""Saved pose: atomic writes, strict reads with a reason for every defect."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from services.localiser import state as st
from services.localiser.state import SavedPose, StateError, load_state, save_state


def _saved():
    return SavedPose(np.array([1.0, 2.0, 0.1]), np.diag([0.04, 0.01, 0.0]), 42)


def test_round_trip_and_no_temp_file_left(tmp_path):
    path = tmp_path / "deep" / "pose.json"
    save_state(path, _saved())
    save_state(path, _saved())
    back = load_state(path)
    np.testing.assert_array_equal(back.pose, [1.0, 2.0, 0.1])
    np.testing.assert_array_equal(back.covariance, np.diag([0.04, 0.01, 0.0]))
    assert back.stamp_ns == 42 and os.listdir(path.parent) == ["pose.json"]
    np.testing.assert_allclose(back.sigma((0.05, 0.05, 0.05)), [0.2, 0.1, 0.05])


def test_a_failed_write_keeps_the_previous_state(tmp_path, monkeypatch):
    path = tmp_path / "pose.json"
    save_state(path, _saved())

    def broken(*_):
        raise OSError("disk full")

    monkeypatch.setattr(st.os, "replace", broken)
    with pytest.raises(OSError, match="disk full"):
        save_state(path, SavedPose(np.zeros(3), np.eye(3), 7))
    assert load_state(path).stamp_ns == 42 and os.listdir(tmp_path) == ["pose.json"]


@pytest.mark.parametrize(
    ("content", "reason"),
    [(None, "file missing"), ("{oops", "not valid JSON"), ("[]", "not a localiser state"),
     ({"version": 9}, "unsupported version"), ({"pose": [1, 2]}, "pose must be"),
     ({"covariance": [[1, 0, 0], [1, 1, 0], [0, 0, 1]]}, "symmetric"),
     ({"pose": [0, float("nan"), 0]}, "pose must be"), ({"stamp_ns": -1}, "stamp_ns")],
)  # fmt: skip
def test_defects_are_named(tmp_path, content, reason):
    path = tmp_path / "pose.json"
    if isinstance(content, dict):
        save_state(path, _saved())
        body = json.loads(path.read_text())
        body.update(content)
        path.write_text(json.dumps(body))
    elif content is not None:
        path.write_text(content)
    with pytest.raises(StateError, match=reason) as err:
        load_state(path)
    assert str(path) in str(err.value)
