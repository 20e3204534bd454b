"""The filter's likelihood end to end: tempering per reading, laser-off scans, foreign spectra,
fusion of range and materials (issue 12)."""

from dataclasses import replace

import numpy as np
import pytest

from raspectloc_common.config import from_mapping
from raspectloc_common.errors import ConfigError
from raspectloc_common.material_map import Material, MaterialMap
from raspectloc_common.mcl.filter import MaterialMcl, Scan
from raspectloc_common.mcl.motion import OdometryMotionModelParams
from raspectloc_common.mcl.params import FilterParams
from raspectloc_common.sim.probe import ProbePhysicsParams, ProbeSimulator
from raspectloc_common.spectra import PreprocessingParams, Preprocessor

from .conftest import AXIS, _peak

TRUTH = np.array([2.0, 1.5, 0.3])
PARAMS = FilterParams(
    particles=200, update_min_d=0.0, update_min_a=0.0, max_range=12.0, resample_ess_ratio=1e-9,
    anneal_first_update=False,
    motion=OdometryMotionModelParams(alpha1=0.02, alpha2=0.02, alpha3=0.02, alpha4=0.02),
)  # fmt: skip


def _readings(room, bearings, seed=0, pose=TRUTH):
    probe = ProbeSimulator(room, ProbePhysicsParams())
    rng = np.random.default_rng(seed)
    return probe.read(np.repeat(pose[None], bearings.size, 0), bearings, rng, with_ranges=True)


def _filter(room, params, seed=0):
    mcl = MaterialMcl(room, params, Preprocessor(PreprocessingParams(), room.axis), seed)
    mcl.initialise_gaussian(TRUTH, np.array([0.3, 0.3, 0.3]))
    return mcl


@pytest.mark.parametrize(
    "overrides",
    [{}, {"eps_range": 0.5, "eps_material": 0.5}, {"eps_range": 1.0, "eps_material": 0.0,
                                                   "range_model": "beam"}],
)  # fmt: skip
def test_tempering_does_not_depend_on_how_readings_are_grouped(room, overrides):
    """72 readings as one scan, or as 8 scans of 9 with the same (still) odometry: same weights."""
    params = replace(PARAMS, **overrides)
    bearings = np.deg2rad(np.arange(0, 360, 5.0))
    r = _readings(room, bearings)
    stamps = np.repeat(np.arange(8.0), 9)
    one, split = _filter(room, params), _filter(room, params)
    for mcl in (one, split):
        mcl.add_odometry(np.arange(9.0), np.zeros((9, 3)))
    assert one.process_scan(Scan(stamps, bearings, r.ranges, r.spectra, r.has_spectrum))
    for k in range(8):
        s = slice(9 * k, 9 * k + 9)
        scan = Scan(stamps[s], bearings[s], r.ranges[s], r.spectra[s], r.has_spectrum[s])
        assert split.process_scan(scan) is not None
    np.testing.assert_allclose(split.poses, one.poses, rtol=0, atol=1e-12)
    np.testing.assert_allclose(split.log_weights, one.log_weights, rtol=0, atol=1e-9)
    assert np.ptp(one.log_weights) > 1.0  # the readings did move the weights


def _dark_scan(room, laser_on, with_ranges=False):
    bearings = np.deg2rad(np.arange(-180, 180, 2.0))
    r = _readings(room, bearings)
    ranges = r.ranges if with_ranges else np.full(bearings.size, np.nan)
    # Laser off: the probe reads no spectrum anywhere.
    return Scan(np.zeros(bearings.size), bearings, ranges, np.zeros_like(r.spectra),
                np.zeros(bearings.size, bool), laser_on=laser_on)  # fmt: skip


def test_a_laser_off_scan_carries_no_material_evidence(room):
    mcl = _filter(room, PARAMS)
    mcl.add_odometry([0.0, 1.0], np.zeros((2, 3)))
    before = mcl.log_weights.copy()
    assert mcl.process_scan(_dark_scan(room, laser_on=False)) is not None
    np.testing.assert_array_equal(mcl.log_weights, before)
    assert mcl.counters["readings_no_laser"] == 180
    # The same dark readings taken as laser-on (the old behaviour for every dark scan) move the
    # weights: "no spectrum" is then evidence for open space.
    old = _filter(room, PARAMS)
    old.add_odometry([0.0, 1.0], np.zeros((2, 3)))
    old.process_scan(_dark_scan(room, laser_on=True))
    assert np.ptp(old.log_weights) > 0.3


def test_a_laser_off_scan_still_counts_its_ranges(room):
    params = replace(PARAMS, eps_range=0.5, eps_material=0.5)
    mcl = _filter(room, params)
    dark = mcl._observe(_dark_scan(room, laser_on=False, with_ranges=True), np.zeros(3))
    ranges_only = _filter(room, replace(params, eps_material=0.0))
    got = mcl._log_likelihood(mcl.poses, dark)
    want = ranges_only._log_likelihood(mcl.poses, dark)
    np.testing.assert_allclose(got, want, rtol=1e-12)  # eps_range 0.5 in both
    assert np.ptp(got) > 1.0


def test_invalid_readings_carry_no_material_evidence(room):
    bearings = np.deg2rad(np.arange(-180, 180, 2.0))
    r = _readings(room, bearings)
    mcl = _filter(room, PARAMS)
    scan = Scan(np.zeros(bearings.size), bearings, r.ranges, r.spectra, r.has_spectrum,
                valid=np.zeros(bearings.size, bool))  # fmt: skip
    obs = mcl._observe(scan, np.zeros(3))
    assert not obs.evidence.any() and mcl.counters["readings_invalid"] == 180
    np.testing.assert_array_equal(
        mcl._log_likelihood(mcl.poses, obs)[mcl.map.is_free_at(mcl.poses[:, :2])], 0.0
    )


def test_a_foreign_spectrum_gives_equal_weights(room):
    """A spectrum unlike every library entry: particles whose rays hit different materials get
    the same weight (in the old likelihood field it was a full vote for the nearest material)."""
    foreign = 1000.0 * np.exp(-0.5 * ((AXIS.wavenumbers - 1200.0) / 5.0) ** 2)  # no library peak
    east = np.array([4.05, 3.05, 0.0])
    poses = np.stack([east + [0, 0, a] for a in (0.0, np.pi / 2, np.pi, -np.pi / 2)])
    for model in ("beam", "likelihood_field"):
        mcl = _filter(room, replace(PARAMS, material_model=model))
        scan = Scan(np.zeros(1), np.array([0.0]), np.array([3.95]), foreign[None, :],
                    np.array([True]))  # fmt: skip
        obs = mcl._observe(scan, np.zeros(3))
        assert not obs.evidence[0] and mcl.counters["readings_foreign"] == 1
        log_lik = mcl._log_likelihood(poses, obs)
        np.testing.assert_array_equal(log_lik, log_lik[0])
        # A library spectrum read the same way does separate them.
        known = replace(scan, counts=1000.0 * _peak(500.0)[None, :])  # material B, the east wall
        assert np.ptp(mcl._log_likelihood(poses, mcl._observe(known, np.zeros(3)))) > 0.05


def _symmetric_room() -> MaterialMap:
    """The four-wall room without its pillar: range alone cannot tell a pose from its mirror
    through the room's centre; the walls' four materials can."""
    h, w = 62, 82
    lid = np.full((h, w), -1, dtype=np.int32)
    lid[0, :], lid[:, -1], lid[-1, :], lid[:, 0] = 0, 1, 2, 3
    materials = [Material(n, (i, 0, 0), i) for i, n in enumerate("ABCD")]
    spectra = np.stack([_peak(c) for c in (300.0, 500.0, 700.0, 900.0)]) * 1000.0
    return MaterialMap(0.1, (-0.1, -0.1, 0.0), lid, materials, spectra, list("ABCD"), AXIS)


def test_range_and_materials_together_beat_either_alone():
    """Candidates: the truth, its mirror (same ranges, other materials) and the truth shifted
    0.2 m along the wall (same materials, other ranges). Range alone cannot reject the mirror,
    materials alone hardly the shift; their product picks the truth."""
    room = _symmetric_room()
    bearings = np.deg2rad(np.arange(-180, 180, 2.0))
    r = _readings(room, bearings, pose=TRUTH)
    scan = Scan(np.zeros(bearings.size), bearings, r.ranges, r.spectra, r.has_spectrum)
    mirror = np.array([8.0 - TRUTH[0], 6.0 - TRUTH[1], TRUTH[2] - np.pi])
    poses = np.stack([TRUTH, mirror, TRUTH + [0.2, 0.0, 0.0]])
    p_truth = {}
    for name, eps in {"range": (1.0, 0.0), "materials": (0.0, 1.0), "both": (0.5, 0.5)}.items():
        mcl = _filter(room, replace(PARAMS, eps_range=eps[0], eps_material=eps[1]))
        log_lik = mcl._log_likelihood(poses, mcl._observe(scan, np.zeros(3)))
        p_truth[name] = float(np.exp(log_lik[0] - np.logaddexp.reduce(log_lik)))
    assert p_truth["both"] > 0.9
    assert p_truth["both"] > p_truth["range"] + 0.2 and p_truth["both"] > p_truth["materials"] + 0.2


def test_removed_tempering_keys_are_refused_with_their_replacement():
    with pytest.raises(ConfigError, match="independent_readings.*reading_temperature"):
        from_mapping(FilterParams, {"independent_readings": 36.0}, "filter")
    with pytest.raises(ConfigError, match="temperature.*reading_temperature"):
        from_mapping(FilterParams, {"temperature": 0.1}, "filter")
    with pytest.raises(ValueError, match="reading_temperature"):
        FilterParams(reading_temperature=0.0)
    with pytest.raises(ValueError, match="foreign_likelihood"):
        FilterParams(foreign_likelihood=1.5)
