"""Built-in presets carry the issue's settings; preset files are mapped strictly."""

from __future__ import annotations

import json
import math

import pytest

from raspectloc_common.errors import ConfigError
from raspectloc_common.sim.presets import SimPreset, load_preset, preset_names
from raspectloc_common.sim.scenario import build_schedule


def test_builtin_names():
    assert {"paper", "cluttered", "probe36"} <= set(preset_names())


def test_paper_preset():
    p = load_preset("paper")
    assert p.name == "paper"
    assert p.scan.mode == "sweep" and p.scan.bearings == 361
    sched = build_schedule(p.scan, 0.0, 1.0)
    steps = [math.degrees(b) for b in sched.bearings[0]]
    assert steps[1] - steps[0] == pytest.approx(1.0) and steps[0] == pytest.approx(-180.0)
    assert p.probe.max_range_m == 12.0
    assert p.probe.range_noise_sigma_m == 0.01
    assert p.probe.peak_signal_e_at_1m * p.probe.exposure <= 10_000.0
    assert p.probe.read_noise_e == 10.0
    assert p.probe.fluorescence.amplitude_e_at_1m[1] > 0
    assert p.filter["update_min_d"] == 0.26 and p.filter["update_min_a"] == 0.26
    assert all(f"alpha{i}" in p.filter for i in range(1, 5))
    drift = p.odometry.drift()
    assert drift["distance_std_per_sqrt_m"] == pytest.approx(0.02, rel=0.01)
    assert drift["yaw_std_deg_per_sqrt_m"] == pytest.approx(1.0, rel=0.01)
    assert drift["rotation_std_per_sqrt_rad"] == pytest.approx(0.02, rel=0.01)
    assert 0 < drift["distance_bias_fraction"] < 0.02


def test_cluttered_is_paper_plus_clutter():
    paper, cluttered = load_preset("paper"), load_preset("cluttered")
    assert cluttered.name == "cluttered"
    assert cluttered.clutter.count >= 40
    assert cluttered.scan == paper.scan and cluttered.probe == paper.probe
    assert cluttered.odometry == paper.odometry and dict(cluttered.filter) == dict(paper.filter)


def test_probe36_is_a_rotating_probe():
    p = load_preset("probe36")
    assert p.scan.mode == "rotating" and p.scan.bearings == 36 and p.scan.rotation_hz == 1.0
    assert p.probe.max_range_m == 6.0
    sched = build_schedule(p.scan, 0.0, 3.0)
    assert sched.stamps.shape == (3, 36)
    assert len(set(sched.stamps[0])) == 36  # each reading its own stamp


def test_report_has_the_headline_keys_and_is_json():
    rep = load_preset("cluttered").report()
    for key in ("bearings", "max_range_m", "peak_signal_e_at_1m", "read_noise_e", "fluorescence",
                "clutter_obstacles", "odometry", "scan", "probe", "filter"):  # fmt: skip
        assert key in rep
    assert rep["bearings"] == 361 and rep["clutter_obstacles"] >= 40
    assert "drift" in rep["odometry"]
    json.dumps(rep)


def test_unknown_key_names_the_file_and_field(tmp_path):
    f = tmp_path / "mine.yaml"
    f.write_text("base: paper\nprobe:\n  max_rang_m: 3.0\n")
    with pytest.raises(ConfigError, match=r"mine\.yaml.*probe.*max_rang_m"):
        load_preset(f)
    f.write_text("scan_rate: 3\n")
    with pytest.raises(ConfigError, match=r"mine\.yaml.*scan_rate"):
        load_preset(f)


def test_bad_value_and_unknown_name(tmp_path):
    f = tmp_path / "neg.yaml"
    f.write_text("probe:\n  read_noise_e: -1\n")
    with pytest.raises(ConfigError, match=r"neg\.yaml.*read_noise_e"):
        load_preset(f)
    with pytest.raises(ConfigError, match=r"unknown preset 'papr'.*paper"):
        load_preset("papr")
    f.write_text("filter:\n  alpha1: [1, 2]\n")
    with pytest.raises(ConfigError, match=r"filter\.alpha1"):
        load_preset(f)


def test_base_merges_sections(tmp_path):
    f = tmp_path / "short.yaml"
    f.write_text("base: paper\nprobe:\n  max_range_m: 3.0\nfilter:\n  update_min_d: 0.1\n")
    p = load_preset(str(f))
    assert p.name == "short" and p.probe.max_range_m == 3.0
    assert p.probe.read_noise_e == 10.0 and p.filter["update_min_a"] == 0.26
    assert p.filter["update_min_d"] == 0.1
    cyc = tmp_path / "cyc.yaml"
    cyc.write_text("base: cyc.yaml\n")
    with pytest.raises(ConfigError, match="base"):
        load_preset(cyc)


def test_preset_is_frozen():
    p = SimPreset(filter={"update_min_d": 0.2})
    with pytest.raises(TypeError):
        p.filter["update_min_d"] = 0.3  # type: ignore[index]
