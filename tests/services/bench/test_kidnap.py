"""The kidnap jobs and segments of ``raspectloc bench global``."""

from __future__ import annotations

import pytest

from services.bench import kidnap


def test_jobs_cover_every_map_mode_injection_and_seed():
    sources = {"hotel": {"map_dir": "m", "tour": ""}}
    jobs = kidnap.jobs(["hotel"], ["materials", "range"], [0, 1, 2], sources, {"particles": 5}, 4.0)
    assert len(jobs) == 2 * 3 * 3
    assert {j["injection"] for j in jobs} == set(kidnap.INJECTIONS)
    assert all(j["kind"] == "kidnap" and j["duration"] == 4.0 and j["particles"] == 5 for j in jobs)
    some = kidnap.jobs(["hotel"], ["range"], [0], sources, {}, None, ["fast", "off"])
    assert [j["injection"] for j in some] == ["off", "fast"]


def test_injection_settings_are_valid_filter_settings():
    from raspectloc_common.mcl.params import FilterParams

    assert kidnap.INJECTIONS["off"] == {"alpha_slow": 0.0, "alpha_fast": 0.0}
    for rates in kidnap.INJECTIONS.values():
        FilterParams(**rates)  # raises if alpha_fast <= alpha_slow with injection on


def test_hotel_segments_teleport_to_an_identical_corridor_spot():
    before, after = kidnap.segments({"map": "hotel"})
    assert before.poses[-1, :2].tolist() == pytest.approx([21.5, 7.5])
    assert after.poses[0, :2].tolist() == pytest.approx([12.5, 7.5])
    assert before.poses[-1, 2] == pytest.approx(after.poses[0, 2])  # same heading
    # Two rooms (2 x 4.5 m) back: the corridor geometry repeats, the materials do not.
    assert before.poses[-1, 0] - after.poses[0, 0] == pytest.approx(9.0)
    short, short_after = kidnap.segments({"map": "hotel", "duration": 3.0})
    assert short.duration == pytest.approx(3.0) and short_after.duration == pytest.approx(3.0)


def test_cvssp_segments_come_from_tour0(cvssp_dataset):
    before, after = kidnap.segments(
        {"map": "cvssp", "tour": str(cvssp_dataset / "groundtruth" / "tour0.tum")}
    )
    assert before.duration == pytest.approx(60.0, abs=0.1)
    assert after.duration == pytest.approx(80.0, abs=0.1)
    gap = ((after.poses[0, :2] - before.poses[-1, :2]) ** 2).sum() ** 0.5
    assert gap > 10.0
