"""Recordings made by release 0.1.0 still read, replay and localise with the current code.

The fixture ``tests/fixtures/recordings/0.1.0-hotel-probe36.mcap`` was written by the 0.1.0
code itself (commit 1fc5d23; ``make_0_1_0_fixture.py`` beside it, README.md there). It is never
regenerated with newer code: a failure here means a non-additive change to the messages, the
codec, the recording format or the offline runner, not a stale fixture.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from raspectloc_common import codec, keys
from raspectloc_common import messages as m
from raspectloc_common.recording import channel_summary, iter_messages, iter_raw, read_info
from tests.raspectloc_common.test_recording_fixtures import in_superseded_counts_form

REPO = Path(__file__).resolve().parents[2]
FIXTURE = REPO / "tests" / "fixtures" / "recordings" / "0.1.0-hotel-probe36.mcap"
HOTEL = REPO / "maps" / "hotel"

# What make_0_1_0_fixture.py wrote (it prints these counts; README.md lists them too).
COUNTS = {
    keys.SIM_TRUTH: 211,
    keys.ODOM: 351,
    keys.SIM_CLOCK: 358,
    keys.PROBE_SCAN: 7,
    keys.LOC_POSE: 5,
    keys.LOC_DIAGNOSTICS: 1,
}
TYPES = {
    keys.SIM_TRUTH: m.Truth,
    keys.ODOM: m.Odometry,
    keys.SIM_CLOCK: m.Clock,
    keys.PROBE_SCAN: m.ProbeScan,
    keys.LOC_POSE: m.PoseEstimate,
    keys.LOC_DIAGNOSTICS: m.Diagnostics,
}
TOTAL = sum(COUNTS.values())  # 933
ROOT = "rsl/robot"
START_NS = 1_767_225_600_000_000_000  # the script's fixed "receive" clock base
# Decoded by the 0.1.0 code itself from this file (identical with the current code at the time
# the fixture was made): sum of every scan's float32 counts and readings with a spectrum.
SPECTRA_SUM = 128599201.0
READINGS_WITH_SPECTRUM = 229


@pytest.fixture(scope="module")
def decoded():
    return list(iter_messages(FIXTURE))


def test_the_fixture_is_small_and_from_0_1_0():
    assert FIXTURE.stat().st_size < 400 * 1024
    info = read_info(FIXTURE)
    assert info.complete and not info.damage
    assert info.metadata["raspectloc"]["software_version"] == "0.1.0"
    assert info.metadata["raspectloc"]["root"] == ROOT
    assert info.metadata["recorder_stats"] == {"recorded": str(TOTAL), "rejected": "0"}


def test_every_message_decodes_with_the_type_of_its_key(decoded):
    assert Counter(d.topic for d in decoded) == COUNTS
    for d in decoded:
        assert type(d.message) is TYPES[d.topic], d.topic
        assert type(d.message) is keys.DATA_TYPES[d.topic]  # keys still map to the same types
    log = [d.log_time_ns for d in decoded]
    assert log == sorted(log) and log[0] == START_NS


def test_decoded_content_is_what_0_1_0_wrote(decoded):
    by = {}
    for d in decoded:
        by.setdefault(d.topic, []).append(d.message)
    for topic, msgs in by.items():  # per-publisher sequence numbers 0..n-1
        assert [x.header.seq for x in msgs] == list(range(len(msgs))), topic
    scans = by[keys.PROBE_SCAN]
    assert all(s.spectra.dtype == np.float32 and s.spectra.shape == (36, 512) for s in scans)
    assert all(s.header.frame == "robot" and s.probe_id == "sim:probe36" for s in scans)
    assert all(s.laser_power_mw == 100.0 and s.integration_time_s == 0.01 for s in scans)
    assert all(s.axis.n == 512 for s in scans)
    assert sum(float(s.spectra.astype(np.float64).sum()) for s in scans) == SPECTRA_SUM
    assert sum(int(s.has_spectrum.sum()) for s in scans) == READINGS_WITH_SPECTRUM
    assert [s.header.stamp_ns for s in scans] == [int(round((i + 35 / 36) * 1e9)) for i in range(7)]
    last_truth = by[keys.SIM_TRUTH][-1]
    assert last_truth.header.frame == "map" and last_truth.header.stamp_ns == 7_000_000_000
    assert (last_truth.pose.x, last_truth.pose.y, last_truth.pose.yaw) == (5.0, 7.5, 0.0)
    assert by[keys.ODOM][-1].header.frame == "odom"
    assert by[keys.ODOM][-1].twist is None and by[keys.ODOM][-1].covariance is None
    assert by[keys.SIM_CLOCK][-1].sim_time_ns == 7_000_000_000
    for pose in by[keys.LOC_POSE]:
        assert pose.header.frame == "map" and pose.particle_count == 1000 and pose.converged
        assert pose.covariance.shape == (3, 3)
    (diag,) = by[keys.LOC_DIAGNOSTICS]
    assert diag.service == "localiser"
    assert dict(diag.counters) == {
        "scans_received": 7, "scans_processed": 7, "updates": 7, "particles": 1000,
        "odometry_received": 351, "position_std_m": 0.05,
    }  # fmt: skip


def test_payloads_reencode_byte_for_byte():
    # The current encoder writes 0.1.0's payloads exactly: the wire form did not change.
    for raw in iter_raw(FIXTURE):
        cls = codec.type_for_encoding(raw.encoding)
        assert raw.encoding == cls.ENCODING
        assert codec.encode(codec.decode(raw.data, cls)) == raw.data, raw.topic


def test_the_mcap_library_reads_the_same_channels_and_counts():
    from mcap.reader import make_reader

    with open(FIXTURE, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "raspectloc"
        summary = reader.get_summary()
        seen = Counter(ch.topic for _, ch, _ in reader.iter_messages())
    assert seen == COUNTS
    channels = {c.topic: c for c in summary.channels.values()}
    assert set(channels) == set(COUNTS)
    stats = summary.statistics.channel_message_counts
    assert {c.topic: stats[cid] for cid, c in summary.channels.items()} == COUNTS
    assert summary.statistics.message_count == TOTAL
    for topic, ch in channels.items():
        cls = TYPES[topic]
        assert ch.message_encoding == "msgpack"
        assert ch.metadata == {
            "zenoh_encoding": cls.ENCODING, "zenoh_key": f"{ROOT}/{topic}",
            "schema_name": cls.TYPE_NAME, "schema_version": str(cls.VERSION),
        }  # fmt: skip
        schema = summary.schemas[ch.schema_id]
        assert schema.name == cls.TYPE_NAME and schema.encoding == "jsonschema"
        assert json.loads(schema.data)["properties"]["type"] == {"const": cls.TYPE_NAME}
    assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
    assert channel_summary(FIXTURE) == {(t, TYPES[t].ENCODING): n for t, n in COUNTS.items()}


def test_run_recording_localises_it_on_the_hotel_map(decoded):
    from raspectloc_common.experiment import InitialPose, filter_params_for, run_recording
    from raspectloc_common.material_map import MaterialMap
    from raspectloc_common.sim.presets import load_preset
    from raspectloc_common.spectra import PreprocessingParams

    params = filter_params_for(load_preset("probe36"))
    result = run_recording(
        FIXTURE, MaterialMap.load(HOTEL), params, PreprocessingParams(),
        InitialPose((0.3, 0.3, 0.3)), seed=0,
    )  # fmt: skip
    report = result.report
    assert report["scans"] == 7
    assert report["updates"] >= 5
    assert report["final_error_m"] < 0.3
    assert report["metrics"]["ate"]["translation_m"]["rmse"] < 0.3
    # Once converged, 0.1.0's own estimates (loc/pose) are where today's filter puts the robot,
    # within 0.2 m. The first two updates are left out: how fast a coarse start converges is the
    # filter's behaviour, not the data's (the per-reading tempering of issue 12 makes the first
    # update of a 36-reading scan weaker than 0.1.0's min(1, 36/R); it is 0.67 m off at the
    # first update, 0.26 m at the second, then within 0.04 m of 0.1.0's).
    recorded = [d.message for d in decoded if d.topic == keys.LOC_POSE]
    assert len(recorded) == 5
    stamps_ns = np.rint(result.estimate.stamps * 1e9).astype(np.int64)
    for pose in recorded[2:]:
        (k,) = np.flatnonzero(stamps_ns == pose.header.stamp_ns)
        x, y = result.estimate.poses[k, :2]
        assert np.hypot(x - pose.pose.x, y - pose.pose.y) < 0.2


def test_localise_cli_over_it(tmp_path, capsys):
    from services.cli import main

    report = tmp_path / "report.json"
    code = main([
        "localise", "--map", str(HOTEL), "--recording", str(FIXTURE), "--preset", "probe36",
        "--init-sigma", "0.3", "0.3", "0.3", "--quiet", "--report", str(report),
    ])  # fmt: skip
    assert code == 0
    assert "updates 7 from 7 scans" in capsys.readouterr().out
    assert json.loads(report.read_text())["final_error_m"] < 0.3


def test_info_cli_exits_0(capsys):
    from services.cli import main

    assert main(["info", str(FIXTURE)]) == 0
    out = capsys.readouterr().out
    assert "complete" in out and "933" in out
    assert main(["info", str(FIXTURE), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["complete"] and data["messages"] == TOTAL
    assert {t["topic"]: t["count"] for t in data["topics"]} == COUNTS
    assert {t["topic"]: t["encoding"] for t in data["topics"]} == {
        t: TYPES[t].ENCODING for t in COUNTS
    }


def test_the_replay_selection_plays_every_message():
    # What `raspectloc replay` publishes, without a bus: the channels it declares up front
    # (from the summary) and the messages of one pass, byte for byte.
    from services.replay.service import ReplayParams, _expected, _selection

    params = ReplayParams(input=str(FIXTURE))
    total, channels = _expected(params, [FIXTURE])
    assert total == TOTAL
    assert sorted(channels) == sorted((t, TYPES[t].ENCODING) for t in COUNTS)
    played = list(_selection(params, FIXTURE))
    assert [r.data for r in played] == [r.data for r in iter_raw(FIXTURE)]
    clocked = ReplayParams(input=str(FIXTURE), clock=True)
    assert _expected(clocked, [FIXTURE])[0] == TOTAL - COUNTS[keys.SIM_CLOCK]
    assert sum(1 for _ in _selection(clocked, FIXTURE)) == TOTAL - COUNTS[keys.SIM_CLOCK]


@pytest.mark.reliability
def test_every_committed_fixture_reads_and_reencodes_byte_for_byte(reliability_figures):
    """Every recording ever committed as a fixture (one per version) still reads with this
    version: nothing skipped, every payload re-encoded as it was written."""
    from raspectloc_common.recording import SkippedMessages

    fixtures = sorted(FIXTURE.parent.glob("*.mcap"))
    assert len(fixtures) >= 2  # 0.1.0's and 0.2's at least
    for path in fixtures:
        skipped = SkippedMessages()
        decoded = sum(1 for _ in iter_messages(path, skipped=skipped))
        raw = list(iter_raw(path))
        same = superseded = 0
        for r in raw:
            message = codec.decode(r.data, codec.type_for_encoding(r.encoding))
            again = codec.encode(message)
            if again == r.data:
                same += 1
            elif in_superseded_counts_form(r.data):
                # uint16 spectra in 0.2-dev's first layout (plain byte planes) are written in
                # the delta form now: the values must come back exactly.
                back = codec.decode(again, type(message))
                assert back.spectra.dtype == np.uint16, path.name
                np.testing.assert_array_equal(back.spectra, message.spectra)
                superseded += 1
        types = sorted({codec.type_for_encoding(r.encoding).TYPE_NAME for r in raw})
        assert skipped.total == 0 and decoded == len(raw) == same + superseded, path.name
        reliability_figures[path.name] = {
            "messages": len(raw), "skipped": skipped.total, "reencoded_byte_for_byte": same,
            "reencoded_in_the_current_counts_form": superseded, "types": len(types),
        }  # fmt: skip
    reliability_figures["injected"] = "recordings made by earlier versions, read by this one"
