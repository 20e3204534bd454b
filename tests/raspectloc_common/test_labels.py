"""The label baseline: a confusion matrix measured from simulated readings, and a run with it."""

from pathlib import Path

import numpy as np
import pytest

from raspectloc_common.experiment import InitialPose, filter_params_for, run_scenario
from raspectloc_common.labels import confusion_table, measure_confusion
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.mcl.filter import MaterialMcl, Scan
from raspectloc_common.mcl.sensors import MaterialLabelModelParams
from raspectloc_common.sim.presets import load_preset
from raspectloc_common.sim.scenario import Scenario
from raspectloc_common.spectra import PreprocessingParams, Preprocessor
from raspectloc_common.trajectory import Trajectory

HOTEL = Path(__file__).resolve().parents[2] / "maps" / "hotel"


def corridor_truth(duration=20.0, speed=0.5):
    t = np.arange(0.0, duration + 1e-9, 1 / 30)
    poses = np.column_stack([3.0 + speed * t, np.full_like(t, 7.5), np.zeros_like(t)])
    return Trajectory(t, poses, "corridor")


@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    path = tmp_path_factory.mktemp("preset") / "small.yaml"
    path.write_text(
        "base: paper\nscan:\n  bearings: 91\n  bearing_start_deg: -180\n  bearing_stop_deg: 180\n"
    )
    return Scenario.build(MaterialMap.load(HOTEL), corridor_truth(), load_preset(path), 3, True)


def test_confusion_counts_every_evidence_reading_once(scenario):
    params = filter_params_for(scenario.preset, particles=10)
    counts = measure_confusion(scenario, params, max_readings=10**6, prior_count=0.0)
    m = scenario.map.spectra.shape[0]
    assert counts.shape == (m + 1, m + 1)
    # Every scan was taken (max_readings never reached): each reading is counted once unless
    # it is "none of the library" (the laser is always on in the paper preset).
    mcl = MaterialMcl(scenario.map, params, Preprocessor(PreprocessingParams(), scenario.map.axis),
                      np.random.SeedSequence(0))  # fmt: skip
    for i in range(len(scenario)):
        r = scenario.scan(i)
        mcl.match_readings(Scan(r.stamps, r.bearings, r.ranges, r.spectra, r.has_spectrum))
    foreign = mcl.counters["readings_foreign"]
    assert 0 < foreign < 0.3 * scenario.schedule.stamps.size
    assert counts.sum() == pytest.approx(scenario.schedule.stamps.size - foreign)
    # World = map with library spectra: the label mostly is what the map predicts.
    assert np.trace(counts) / counts.sum() > 0.8
    with_prior = measure_confusion(scenario, params, max_readings=10**6, prior_count=1.0)
    np.testing.assert_allclose(with_prior - counts, 1.0)
    headers, rows = confusion_table(counts, list(scenario.map.spectrum_names))
    assert len(headers) == m + 3 and len(rows) == m + 1


def test_bad_arguments_are_refused(scenario):
    params = filter_params_for(scenario.preset, particles=10)
    with pytest.raises(ValueError, match="max_readings"):
        measure_confusion(scenario, params, max_readings=0)
    with pytest.raises(ValueError, match="prior_count"):
        measure_confusion(scenario, params, prior_count=-1.0)


def test_label_model_localises_with_its_measured_confusion(scenario):
    params = filter_params_for(scenario.preset, particles=300)
    counts = measure_confusion(scenario, params)
    params = filter_params_for(
        scenario.preset, particles=300, material_model="label",
        material_label=MaterialLabelModelParams(confusion=tuple(map(tuple, counts))),
    )  # fmt: skip
    result = run_scenario(scenario, params, PreprocessingParams(), InitialPose((0.3, 0.3, 0.2)))
    assert result.report["final_error_m"] < 0.3
    assert result.report["filter"]["material_model"] == "label"
