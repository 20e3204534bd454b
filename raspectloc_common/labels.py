"""The label baseline's confusion matrix, measured from simulated readings.

A label-reporting probe (SeDAR's, and the paper's own implementation) gives each reading one
discrete label: its most likely library material, or "no spectrum". The label model
(``mcl.sensors.MaterialLabelModel``) judges a label through P(label | what the map predicts
along the ray), a confusion matrix. This measures it the way a user would calibrate a real
robot: readings taken at known poses (a simulated tour with its ground truth), each label set
against what the map predicts along the same ray from the true pose. World-map disagreement
(mislabelled walls, open doors) therefore shows up in the matrix, as it would on a real robot.

The labels are the filter's own (its preprocessing, similarity and "none of the library"
rule, through ``MaterialMcl.match_readings``), so the measured matrix fits the model exactly.
Measure on a seed the evaluation does not use.
"""

from __future__ import annotations

import numpy as np

from raspectloc_common.geometry import compose, interpolate_poses
from raspectloc_common.mcl.filter import MaterialMcl, Scan
from raspectloc_common.mcl.observation import Observation
from raspectloc_common.mcl.params import FilterParams
from raspectloc_common.mcl.sensors import reading_labels
from raspectloc_common.sim.scenario import Scenario
from raspectloc_common.spectra import PreprocessingParams, Preprocessor


def measure_confusion(
    scenario: Scenario,
    params: FilterParams,
    preprocessing: PreprocessingParams | None = None,
    max_readings: int = 20_000,
    prior_count: float = 1.0,
) -> np.ndarray:
    """Counts (M + 1, M + 1) of label (columns: 0 no spectrum, l + 1 material l) against the
    map's prediction at the true pose (rows: 0 nothing within ``params.max_range``, k + 1
    material k), plus ``prior_count`` in every cell (so no label is impossible).

    Scans are taken evenly along the scenario until about ``max_readings`` readings with
    material evidence have been counted; readings without evidence (laser off, invalid, none of
    the library) are left out, as the model leaves them out.
    """
    if max_readings < 1:
        raise ValueError(f"max_readings: must be >= 1, got {max_readings}")
    if prior_count < 0:
        raise ValueError(f"prior_count: must be >= 0, got {prior_count}")
    grid = scenario.map
    preprocessor = Preprocessor(preprocessing or PreprocessingParams(), grid.axis)
    mcl = MaterialMcl(grid, params, preprocessor, np.random.SeedSequence(0))
    m = grid.spectra.shape[0]
    counts = np.full((m + 1, m + 1), float(prior_count))
    per_scan = max(1, int(scenario.schedule.stamps.shape[1]))
    step = max(1, len(scenario) * per_scan // max_readings)
    frame = np.asarray(params.probe_frame)
    seen = 0
    for i in range(0, len(scenario), step):
        r = scenario.scan(i)
        readings = mcl.match_readings(
            Scan(r.stamps, r.bearings, r.ranges, r.spectra, r.has_spectrum)
        )
        obs = Observation(
            np.zeros((len(readings), 3)), readings.bearings, readings.ranges,
            readings.has_spectrum, readings.likelihood, readings.evidence,
        )  # fmt: skip
        labels = reading_labels(obs)
        keep = labels >= 0
        if not keep.any():
            continue
        robot = interpolate_poses(
            scenario.truth.stamps, scenario.truth.poses, scenario.schedule.stamps[i]
        )
        origin = compose(robot, frame) if np.any(frame) else robot
        expected = grid.cast_rays(origin[:, :2], robot[:, 2] + r.bearings, params.max_range)
        np.add.at(counts, (expected.material[keep] + 1, labels[keep]), 1.0)
        seen += int(keep.sum())
        if seen >= max_readings:
            break
    return counts


def confusion_table(counts: np.ndarray, names: list[str]) -> tuple[list[str], list[list[str]]]:
    """Headers and rows (percent of each expected category's readings) for a report."""
    labels = ["(none)", *names]
    totals = counts.sum(axis=1, keepdims=True)
    share = 100.0 * counts / np.maximum(totals, 1e-12)
    headers = ["map predicts \\ label", *labels, "readings"]
    rows = [
        [labels[k], *[f"{v:.1f}" for v in share[k]], f"{int(round(totals[k, 0]))}"]
        for k in range(counts.shape[0])
    ]
    return headers, rows
