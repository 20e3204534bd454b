"""The localiser's state file across a power cut (issue 17, durability).

``save_state`` must order its system calls so that a power cut at any moment leaves either the
previous state or the new one: the temporary file fsynced before it is renamed over the state
file, the folder fsynced after the rename (checked here by tracing ``os``). A state file that a
power cut (or anything else) damaged anyway (truncated, empty, zeroed like a lost page, binary
garbage, another schema) makes the localiser log one warning naming the file and start from its
configured fallback pose; a good file is used. In process, no Zenoh: the service's own
``_initialise_from_config`` on a small filter.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import numpy as np
import pytest

from services.localiser import state as st
from services.localiser.params import load_config
from services.localiser.service import LocaliserService
from services.localiser.state import SavedPose, load_state, save_state

REPO = Path(__file__).resolve().parents[3]
SAVED = (5.0, 7.0, 0.5)
FALLBACK = (9.0, 7.5, 0.0)


def _saved(x: float = SAVED[0]) -> SavedPose:
    return SavedPose(np.array([x, *SAVED[1:]]), np.diag([1e-4] * 3), 123)


def test_save_orders_fsync_replace_and_folder_fsync(tmp_path, monkeypatch):
    path = tmp_path / "pose.json"
    save_state(path, _saved(1.0))
    events: list[tuple[str, str]] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        real_fsync(fd)
        target = os.readlink(f"/proc/self/fd/{fd}")
        events.append(("fsync", "folder" if os.path.isdir(target) else Path(target).name))

    def replace(src, dst):
        events.append(("replace", f"{Path(src).name} -> {Path(dst).name}"))
        real_replace(src, dst)

    monkeypatch.setattr(st.os, "fsync", fsync)
    monkeypatch.setattr(st.os, "replace", replace)
    save_state(path, _saved(2.0))
    (temp_sync, temp), (rename, what), folder = events
    assert temp_sync == "fsync" and temp.startswith(".pose.json.") and temp.endswith(".tmp")
    assert rename == "replace" and what == f"{temp} -> pose.json"
    assert folder == ("fsync", "folder")
    assert load_state(path).pose[0] == 2.0 and os.listdir(tmp_path) == ["pose.json"]


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    folder = tmp_path_factory.mktemp("state_fallback")
    body = {
        "map": str(REPO / "maps" / "hotel"), "filter": {"particles": 300}, "seed": 3,
        "state_file": str(folder / "pose.json"),
        "initial": {"mode": "saved", "sigma": [0.05, 0.05, 0.05],
                    "fallback": {"mode": "gaussian", "pose": list(FALLBACK),
                                 "sigma": [0.05, 0.05, 0.05]}},
    }  # fmt: skip
    cfg = folder / "loc.yaml"
    cfg.write_text(json.dumps({"bus": {"mode": "peer", "root": "test/state"}, "localiser": body}))
    return LocaliserService(load_config(cfg))


def _start(service: LocaliserService, caplog) -> np.ndarray:
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="services.localiser.service"):
        service._initialise_from_config()
    assert service._status["state"] == "running"
    return service.engine.poses.mean(axis=0)


def _damaged(good: bytes) -> dict[str, bytes]:
    rng = np.random.default_rng(17)
    return {
        "empty": b"",
        "truncated to half": good[: len(good) // 2],
        "truncated before the closing brace": good.rstrip()[:-1],
        "zeroed (a lost page)": bytes(len(good)),
        "binary garbage": rng.bytes(len(good)),
        "garbage tail": good[:40] + rng.bytes(len(good) - 40),
        "another format": json.dumps({"format": "someone.else", "version": 1}).encode(),
        "a newer version": good.replace(b'"version": 1', b'"version": 2'),
        "no pose": json.dumps({**json.loads(good), "pose": None}).encode(),
        "a JSON list": b"[1, 2, 3]\n",
    }


@pytest.mark.reliability
def test_a_damaged_state_file_falls_back_to_the_configured_pose(
    service, caplog, reliability_figures
):
    path = Path(service.params.state_file)
    save_state(path, _saved())
    mean = _start(service, caplog)
    assert np.allclose(mean, SAVED, atol=0.02) and not caplog.records  # a good file is used
    damaged, fallbacks = _damaged(path.read_bytes()), 0
    for what, content in damaged.items():
        path.write_bytes(content)
        mean = _start(service, caplog)
        assert np.allclose(mean[:2], FALLBACK[:2], atol=0.05), what
        warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
        assert len(warnings) == 1, (what, warnings)
        assert f"cannot use the saved pose ({path}: " in warnings[0], (what, warnings)
        assert "falling back to gaussian" in warnings[0], (what, warnings)
        fallbacks += 1
    path.unlink()
    path.mkdir()  # a folder where the file should be
    assert np.allclose(_start(service, caplog)[:2], FALLBACK[:2], atol=0.05)
    assert f"({path}: cannot read" in caplog.text
    fallbacks += 1
    path.rmdir()
    save_state(path, _saved())  # and a good file is used again
    assert np.allclose(_start(service, caplog), SAVED, atol=0.02)
    reliability_figures.update(
        injected="state file damaged as a power cut or a bad disk would: " + ", ".join(damaged)
        + ", a folder in its place",
        damaged_files=len(damaged) + 1, started_from_fallback=fallbacks, crashes=0,
        good_file_used=True,
    )  # fmt: skip
