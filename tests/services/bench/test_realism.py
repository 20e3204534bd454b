"""``bench realism``: its settings are what they say, and its report reads the rows right."""

import argparse

import pytest

from services.bench import realism


def test_clean_field_has_no_discrepancy_and_each_row_puts_back_one():
    clean = realism.preset_for(realism.SETTINGS["field, clean / world = map"])
    assert clean.instrument.calibration_offset_cm == 0 and clean.clock.offset_s == 0
    assert tuple(clean.mount.actual) == tuple(clean.mount.nominal)
    assert clean.odometry.wheel.slip_rate_per_m == 0
    assert all(m.fluorescence == (0.0, 0.0) for m in clean.instrument.materials)
    field = realism.preset_for(realism.SETTINGS["field / Gazebo world"])
    assert field.instrument.calibration_offset_cm > 0 and field.clock.offset_s > 0
    for name, check in {
        "calibration shift": lambda p: p.instrument.calibration_offset_cm == field.instrument.calibration_offset_cm,
        "fluorescence": lambda p: p.instrument.materials == field.instrument.materials,
        "clock offset": lambda p: p.clock == field.clock,
        "mount error": lambda p: p.mount == field.mount,
        "wheel slip": lambda p: p.odometry.wheel.slip_rate_per_m == field.odometry.wheel.slip_rate_per_m,
    }.items():  # fmt: skip
        preset = realism.preset_for(realism.SETTINGS[f"field, clean + {name}"])
        assert check(preset), name
        # ...and only that one: the others stay clean.
        others = [preset.instrument.calibration_offset_cm != 0, preset.clock.offset_s != 0,
                  preset.mount != clean.mount, preset.odometry.wheel.slip_rate_per_m != 0,
                  preset.instrument.materials != clean.instrument.materials]  # fmt: skip
        assert sum(others) == 1, name


def _row(setting, tour, seed, ate, final=0.1):
    run = {"ate_rmse": ate, "final_error_m": final, "finite": True, "nees": 2.0, "ess": 0.5}
    return {"setting": setting, "tour": tour, "seed": seed, "runs": {c: dict(run) for c in realism.CONFIGS}}


def test_targets_report_met_missed_and_lost():
    rows = [_row("paper / Gazebo world", t, s, 0.05 + 0.1 * (t == 2)) for t in range(3) for s in range(3)]
    rows += [_row("field / Gazebo world", t, s, 0.07, final=0.1 + s) for t in range(3) for s in range(3)]
    settings, configs = ["paper / Gazebo world", "field / Gazebo world"], list(realism.CONFIGS)
    lines = realism.targets(rows, settings, configs, [0, 1, 2], [])
    text = "\n".join(lines)
    assert "materials LF + ranges" in text and "MISSED by 0.050 m" in text
    assert "field / Gazebo world, combined 0.5/0.5 <= 0.08 m on every tour" in text and ": met" in text
    assert "non-finite pose: 0" in text
    table = "\n".join(realism.accuracy_table(rows, settings, configs, [0, 1, 2]))
    assert "0.070 (0.070-0.070) (2/3)" in table  # seeds 1 and 2 end 1.1 and 2.1 m off: lost


def test_bad_arguments_name_the_flag(tmp_path):
    args = argparse.Namespace(tours=[3], seeds=[0], particles=10, workers=1, global_seeds=0, filter=[],
                              duration_s=None, function="modl2", dataset=tmp_path)  # fmt: skip
    with pytest.raises(Exception, match="--tours: no tour 3"):
        realism.check_arguments(args)
    args.tours = [0]
    with pytest.raises(Exception, match="--dataset"):
        realism.check_arguments(args)
