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


# -- crashes and damage (issue 7, item 6): a state file never blocks a restart --------------


def test_every_truncation_and_garbage_is_a_state_error(tmp_path):
    # What a non-atomic write cut short by a crash would leave: each prefix of a good file.
    path = tmp_path / "pose.json"
    save_state(path, _saved())
    good = path.read_bytes()
    for n in range(len(good)):
        path.write_bytes(good[:n])
        try:
            back = load_state(path)
        except StateError:
            continue
        assert back.stamp_ns == 42 and n >= len(good.rstrip())  # only the newline was cut
    garbage = {
        b"\xff\xfe\x00\x01": "not UTF-8",
        b"[" * 20_000 + b"]" * 20_000: "not valid JSON",  # deeper than the recursion limit
        b" " * (st.MAX_BYTES + 1): "larger than",
        b"": "not valid JSON",
    }
    for content, reason in garbage.items():
        path.write_bytes(content)
        with pytest.raises(StateError, match=reason):
            load_state(path)
    path.unlink()
    path.mkdir()  # a folder where the file should be
    with pytest.raises(StateError, match="cannot read"):
        load_state(path)


SAVER = """
import sys
import numpy as np
from services.localiser.state import SavedPose, save_state
i = 0
while True:
    i += 1
    save_state(sys.argv[1], SavedPose(np.array([i, 2.0, 0.1]), np.eye(3) * 0.01, i))
    if i == 1:
        print("saved", flush=True)
"""


@pytest.mark.reliability
def test_sigkill_during_saves_leaves_a_readable_state(tmp_path, reliability_figures):
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    repo = Path(__file__).resolve().parents[3]
    path = tmp_path / "pose.json"
    rng = np.random.default_rng(7)
    kills, stamps = 12, []
    for _ in range(kills):
        proc = subprocess.Popen(
            [sys.executable, "-c", SAVER, str(path)], cwd=repo, stdout=subprocess.PIPE, text=True
        )
        try:
            assert proc.stdout.readline().strip() == "saved"
            time.sleep(rng.uniform(0.0, 0.05))  # somewhere inside the save loop
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
        back = load_state(path)  # never raises: the file is the last complete save
        assert back.pose[0] == back.stamp_ns >= 1
        stamps.append(back.stamp_ns)
    temps = sorted(tmp_path.glob(".pose.json.*.tmp"))
    reliability_figures.update(
        injected="SIGKILL of a process saving in a loop", kills=kills, loads_ok=len(stamps),
        saves_before_kill_median=int(np.median(stamps)), temp_files_left=len(temps),
    )  # fmt: skip
    # Temp files a crash left behind are removed by a later save once they are stale.
    for tmp in temps:
        os.utime(tmp, (time.time() - st.STALE_TEMP_S - 1,) * 2)
    fresh = tmp_path / ".pose.json.inprogress.tmp"
    fresh.write_text("{")  # a save in progress elsewhere: too young to remove
    save_state(path, _saved())
    assert sorted(p.name for p in tmp_path.iterdir()) == [fresh.name, "pose.json"]


@pytest.mark.reliability
def test_localiser_starts_despite_a_damaged_state_file(
    tmp_path, endpoint, root, router, reliability_figures
):
    from raspectloc_common import keys
    from raspectloc_common.messages import StatusReply, StatusRequest
    from tests.services.localiser.conftest import HOTEL, Service, wait_for, write_config

    state = tmp_path / "pose.json"
    state.write_bytes(b"\xff\x00 half a state file")  # damaged: not even text
    body = {
        "map": str(HOTEL), "state_file": str(state),
        "initial": {"mode": "saved", "fallback": {"mode": "global"}},
    }  # fmt: skip
    cfg = write_config(tmp_path / "loc.yaml", endpoint, root, "localiser", body)
    service = Service("localiser", cfg, "--name", "loc")
    try:
        assert wait_for(lambda: router.alive("loc", timeout=0.2) or service.proc.poll(), 60), (
            service.log()
        )
        assert service.proc.poll() is None, service.log()
        reply = router.query(keys.SRV_LOC_STATUS, StatusRequest(), StatusReply, timeout=5.0)
        assert reply.state == "running"
    finally:
        code = service.stop()
    log = service.log()
    assert f"cannot use the saved pose ({state}: not UTF-8 text" in log, log
    assert "falling back to global" in log and code == 0, log
    reliability_figures.update(
        injected="state file of binary garbage", localiser_state=reply.state,
        reported=next(line for line in log.splitlines() if "cannot use the saved pose" in line),
    )  # fmt: skip
