"""Localiser config: strict sections, preset defaults under filter overrides, the CLI's errors."""

from __future__ import annotations

import pytest

from raspectloc_common.errors import ConfigError
from raspectloc_common.experiment import filter_params_for
from raspectloc_common.sim.presets import load_preset
from services.cli import main
from services.localiser.params import LOCKSTEP_CAPACITY, load_config
from tests.services.localiser.conftest import HOTEL, write_config


def _cfg(tmp_path, **body):
    return write_config(tmp_path / "loc.yaml", "tcp/127.0.0.1:7447", "test/p", "localiser",
                        {"map": str(HOTEL), **body})  # fmt: skip


def test_filter_defaults_come_from_the_preset_then_the_overrides(tmp_path):
    config = load_config(_cfg(tmp_path, filter={"particles": 321, "motion": {"alpha1": 0.5}}))
    preset = filter_params_for(load_preset("paper"))
    assert config.filter.particles == 321 and config.filter.motion.alpha1 == 0.5
    assert config.filter.update_min_d == preset.update_min_d == 0.26
    assert config.bus.mode == "client" and config.params.initial.mode == "global"


def test_command_line_overrides_and_lockstep_capacity(tmp_path):
    config = load_config(_cfg(tmp_path, lockstep=True), root="rsl/other",
                         connect="tcp/10.0.0.2:7447")  # fmt: skip
    assert config.bus.root == "rsl/other" and config.bus.connect == ("tcp/10.0.0.2:7447",)
    assert config.params.ring_capacity == LOCKSTEP_CAPACITY


@pytest.mark.parametrize(
    ("body", "message"),
    [({"particles": 3}, "unknown key 'particles'"),
     ({"filter": {"nonesuch": 1}}, "filter: unknown key 'nonesuch'"),
     ({"filter": {"particles": 0}}, "particles"),
     ({"initial": {"mode": "gaussian"}}, "needs pose"),
     ({"initial": {"mode": "global", "pose": [1, 2, 3]}}, "only used by mode gaussian"),
     ({"initial": {"mode": "saved", "fallback": {"mode": "saved"}}}, "cannot fall back"),
     ({"initial": {"mode": "teleport"}}, "not one of"),
     ({"odometry_timeout_s": 0}, "odometry_timeout_s"),
     ({"scan_capacity": 0}, "scan_capacity"),
     ({"max_future_s": 0}, "max_future_s: must be finite and > 0, got 0"),
     ({"max_time_rate": float("inf")}, "max_time_rate"),
     ({"max_odometry_speed_m_s": -1}, "max_odometry_speed_m_s"),
     ({"max_odometry_yaw_rate_rad_s": 0}, "max_odometry_yaw_rate_rad_s"),
     ({"input_gap_s": 0}, "input_gap_s"),
     ({"max_scan_age_s": -1}, "max_scan_age_s: must be >= 0, got -1"),
     ({"odometry_rebase_after": -1}, "odometry_rebase_after: must be >= 0")],
)  # fmt: skip
def test_bad_values_name_the_file_and_field(tmp_path, body, message):
    with pytest.raises(ConfigError, match=message) as err:
        load_config(_cfg(tmp_path, **body))
    assert "loc.yaml" in str(err.value)


def test_unknown_section_and_cli_exit_status(tmp_path, capsys):
    path = _cfg(tmp_path)
    path.write_text(path.read_text() + "extra: {}\n")
    assert main(["localiser", "--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert "unknown section 'extra'" in err and len(err.strip().splitlines()) == 1
    missing = _cfg(tmp_path, map=str(tmp_path / "nomap"))
    assert main(["localiser", "--config", str(missing)]) == 2
    assert "nomap" in capsys.readouterr().err


def test_help_explains_the_config(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["localiser", "--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert "initial:" in out and "truth_offset" in out and "lockstep" in out


def test_input_policy_reaches_the_odometry_feeder(tmp_path):
    config = load_config(_cfg(tmp_path, max_future_s=2.5, max_odometry_speed_m_s=1.5,
                              odometry_rebase_after=0, max_scan_age_s=0))  # fmt: skip
    policy = config.params.odometry_policy()
    assert (policy.max_future_s, policy.max_speed_m_s, policy.rebase_after) == (2.5, 1.5, 0)
    assert config.params.max_scan_age_s == 0


def test_sensor_mounts_and_readings_settings_from_the_preset_or_the_deployment(tmp_path):
    field = load_config(_cfg(tmp_path, preset="field")).filter
    preset = load_preset("field")
    assert field.probe_mount == tuple(preset.mount.nominal)
    assert field.lidar_mount == tuple(preset.lidar.mount) and field.accumulate_readings
    body = {"probe_mount": [0.2, 0.0, 0.1], "lidar_mount": [0.0, 0.1, 3.14],
            "range_source": "lidar", "accumulate_readings": False}  # fmt: skip
    config = load_config(_cfg(tmp_path, preset="field", filter=body)).filter
    assert config.probe_mount == (0.2, 0.0, 0.1) and config.lidar_mount == (0.0, 0.1, 3.14)
    assert config.range_source == "lidar" and not config.accumulate_readings
    with pytest.raises(ConfigError, match="lidar_mount"):
        load_config(_cfg(tmp_path, filter={"lidar_mount": [0.0, 0.1]}))
