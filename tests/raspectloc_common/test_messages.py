"""Message constructors: validation, immutability, equality, type attributes."""

from __future__ import annotations

import re

import numpy as np
import pytest

from raspectloc_common import messages as m
from raspectloc_common.spectra import SpectralAxis


def scan(**overrides):
    r, n = 3, 4
    fields = dict(
        stamps_ns=np.array([10, 20, 30]),
        bearings=np.array([0.0, 0.1, 0.2]),
        ranges=np.array([1.0, np.nan, 2.5]),
        spectra=np.arange(r * n, dtype=np.float64).reshape(r, n),
        has_spectrum=np.array([True, False, True]),
        axis=SpectralAxis.linear(200.0, 1800.0, n),
        integration_time_s=0.5,
        laser_power_mw=100.0,
        probe_id="sim-paper",
    )
    fields.update(overrides)
    return m.ProbeScan(**fields)


def test_registry_and_encoding_strings():
    assert len(m.MESSAGE_TYPES) == 20  # 0.1.0's 17, LidarScan, MapRequest and MapReply
    for name, cls in m.MESSAGE_TYPES.items():
        assert cls.TYPE_NAME == name
        assert cls.VERSION == 1
        assert cls.ENCODING == f"application/msgpack;raspectloc.{name}/1"
        assert 0 < cls.MAX_BYTES <= 32 * m.MiB
    assert m.ProbeScan.MAX_BYTES > m.Odometry.MAX_BYTES
    with pytest.raises(TypeError):
        m.MESSAGE_TYPES["X"] = m.Ack  # type: ignore[index]


def test_scan_arrays_are_frozen_copies():
    spectra = np.ones((3, 4))
    s = scan(spectra=spectra)
    spectra[0, 0] = 99.0
    assert s.spectra[0, 0] == 1.0
    assert not s.spectra.flags.writeable and not s.stamps_ns.flags.writeable
    assert s.stamps_ns.dtype == np.int64 and s.has_spectrum.dtype == np.bool_
    assert s.n_readings == 3
    with pytest.raises(AttributeError):
        s.probe_id = "other"  # type: ignore[misc]


def test_scan_keeps_float32_spectra_and_converts_ints():
    assert scan(spectra=np.ones((3, 4), np.float32)).spectra.dtype == np.float32
    assert scan(spectra=np.ones((3, 4), np.int32)).spectra.dtype == np.float64


def test_empty_scan_is_valid():
    s = scan(
        stamps_ns=np.zeros(0, np.int64),
        bearings=[],
        ranges=[],
        spectra=np.zeros((0, 4)),
        has_spectrum=np.zeros(0, bool),
    )
    assert s.n_readings == 0


@pytest.mark.parametrize(
    ("overrides", "pattern"),
    [
        ({"spectra": np.ones((3, 5))}, r"spectra: expected shape \(3, 4\)"),
        ({"spectra": np.ones((2, 4))}, r"spectra: expected shape \(3, 4\)"),
        ({"bearings": np.zeros(2)}, "bearings: expected 3 readings"),
        ({"has_spectrum": np.ones(4, bool)}, "has_spectrum: expected 3 readings"),
        ({"ranges": np.array([1.0, np.inf, 1.0])}, "ranges: expected finite values >= 0 or NaN"),
        ({"ranges": np.array([1.0, -1.0, 1.0])}, "ranges: expected finite values >= 0 or NaN"),
        (
            {"bearings": np.array([0.0, np.nan, 0.0])},
            r"bearings: expected finite values, got nan at \(1,\)",
        ),
        (
            {"spectra": np.full((3, 4), np.nan)},
            r"spectra: expected finite values, got nan at \(0, 0\)",
        ),
        ({"stamps_ns": np.array([1, -2, 3])}, "stamps_ns: expected values >= 0, got -2"),
        (
            {"stamps_ns": np.array([1.0, 2.0, 3.0])},
            "stamps_ns: expected dtype kind 'iu', got float64",
        ),
        (
            {"stamps_ns": np.array([2**63, 1, 2], dtype=np.uint64)},
            "stamps_ns: value .* exceeds int64",
        ),
        ({"has_spectrum": np.array([1, 0, 1])}, "has_spectrum: expected dtype kind 'b', got int64"),
        ({"bearings": np.zeros((3, 1))}, r"bearings: expected a 1-D array, got shape \(3, 1\)"),
        ({"integration_time_s": 0.0}, "integration_time_s: expected a number > 0.0, got 0.0"),
        ({"laser_power_mw": -1}, "laser_power_mw: expected a number >= 0.0, got -1.0"),
        ({"laser_power_mw": float("nan")}, "laser_power_mw: expected a finite number, got nan"),
        ({"integration_time_s": True}, "integration_time_s: expected a number, got bool"),
        ({"axis": np.arange(4.0)}, "axis: expected a SpectralAxis, got ndarray"),
        ({"probe_id": "x" * 65}, "probe_id: expected at most 64 characters, got 65"),
        ({"header": (0, 0, "")}, "header: expected a Header, got tuple"),
    ],
)
def test_scan_rejects(overrides, pattern):
    with pytest.raises((ValueError, TypeError), match=pattern):
        scan(**overrides)


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"seq": -1}, r"header.seq: expected an integer in \[0, "),
        ({"seq": True}, "header.seq: expected an integer, got bool"),
        (
            {"stamp_ns": 2**63},
            r"header.stamp_ns: expected an integer in \[0, 9223372036854775807\]",
        ),
        ({"stamp_ns": 1.5}, "header.stamp_ns: expected an integer, got float"),
        ({"frame": 3}, "header.frame: expected a string, got int"),
    ],
)
def test_header_rejects(kwargs, pattern):
    with pytest.raises((ValueError, TypeError), match=pattern):
        m.Header(**kwargs)


def test_header_accepts_numpy_integers():
    assert m.Header(seq=np.int64(3), stamp_ns=np.uint32(7)) == m.Header(seq=3, stamp_ns=7)


@pytest.mark.parametrize(
    ("cov", "pattern"),
    [
        (np.eye(2), r"covariance: expected shape \(3, 3\)"),
        (np.array([[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]), "covariance: expected a symmetric matrix"),
        (np.diag([1.0, -1.0, 1.0]), r"covariance: variances \(diagonal\) must be >= 0"),
        (np.diag([1.0, np.nan, 1.0]), "covariance: expected finite values"),
    ],
)
def test_covariance_rejects(cov, pattern):
    with pytest.raises(ValueError, match=pattern):
        m.PoseEstimate(
            pose=m.Pose2D(0, 0, 0),
            covariance=cov,
            particle_count=1,
            converged=False,
            update_stamp_ns=0,
        )


def _pose_with(cov: np.ndarray) -> m.PoseEstimate:
    return m.PoseEstimate(pose=m.Pose2D(0, 0, 0), covariance=cov, particle_count=1,
                          converged=False, update_stamp_ns=0)  # fmt: skip


def test_covariance_symmetry_tolerance_is_numpys_allclose():
    # Rounding noise passes, more does not, exactly where np.allclose(cov, cov.T, rtol=0,
    # atol=1e-9 * (1 + max|cov|)) puts the edge (1 + max|cov| = 5 here).
    verdicts = []
    for gap in (0.0, 0.99e-9, 1.01e-9, 1e-6, -1e-6):
        cov = np.diag([4.0, 2.0, 1.0])
        cov[0, 2] += gap * 5.0
        symmetric = np.allclose(cov, cov.T, rtol=0.0, atol=1e-9 * 5.0)
        verdicts.append(symmetric)
        if symmetric:
            assert np.array_equal(_pose_with(cov).covariance, cov)
        else:
            with pytest.raises(ValueError, match="expected a symmetric matrix"):
                _pose_with(cov)
    assert verdicts == [True, True, False, False, False]  # both sides of the edge


def test_pose_and_twist_reject_non_finite():
    with pytest.raises(ValueError, match="pose.yaw: expected a finite number, got inf"):
        m.Pose2D(0.0, 0.0, float("inf"))
    with pytest.raises(TypeError, match="twist.vx: expected a number, got str"):
        m.Twist2D("1", 0.0, 0.0)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="pose: expected a Pose2D, got tuple"):
        m.Truth(pose=(0.0, 0.0, 0.0))  # type: ignore[arg-type]


def test_particle_cloud_rejects():
    with pytest.raises(ValueError, match=r"poses: expected shape \(N, 3\), got \(2, 2\)"):
        m.ParticleCloud(poses=np.zeros((2, 2)), weights=np.ones(2))
    with pytest.raises(ValueError, match="weights: expected 2 values"):
        m.ParticleCloud(poses=np.zeros((2, 3)), weights=np.ones(3))
    with pytest.raises(ValueError, match="weights: expected values >= 0"):
        m.ParticleCloud(poses=np.zeros((2, 3)), weights=np.array([1.0, -0.1]))


def test_counters_validate_and_are_read_only():
    d = m.Diagnostics(service="localiser", counters={"scans_received": 3, "last_latency_s": 0.01})
    assert d.counters["scans_received"] == 3
    with pytest.raises(TypeError):
        d.counters["x"] = 1  # type: ignore[index]
    with pytest.raises(TypeError, match=r"counters\['ok'\]: expected a number, got bool"):
        m.Diagnostics(service="s", counters={"ok": True})
    with pytest.raises(ValueError, match=r"counters\['lat'\]: expected a finite number, got nan"):
        m.Diagnostics(service="s", counters={"lat": float("nan")})
    with pytest.raises(ValueError, match="counters key: expected a non-empty string"):
        m.Diagnostics(service="s", counters={"": 1})
    with pytest.raises(ValueError, match="counters: expected at most 256 entries"):
        m.Diagnostics(service="s", counters={f"c{i}": i for i in range(257)})
    with pytest.raises(ValueError, match="service: expected a non-empty string"):
        m.Diagnostics(service="")


def test_probe_config_request_optional_fields():
    assert m.ProbeConfigRequest().integration_time_s is None
    assert m.ProbeConfigRequest(laser_power_mw=5).laser_power_mw == 5.0
    with pytest.raises(ValueError, match="integration_time_s: expected a number > 0.0"):
        m.ProbeConfigRequest(integration_time_s=-1.0)


def test_text_limits():
    assert m.ErrorReply(code="bad_request", message="x" * 4096).message == "x" * 4096
    with pytest.raises(ValueError, match="message: expected at most 4096 characters"):
        m.Ack(message="x" * 4097)
    with pytest.raises(ValueError, match="code: expected a non-empty string"):
        m.ErrorReply(code="")


def test_equality_is_by_value_with_nan_and_dtype():
    assert scan() == scan()
    assert scan() != scan(ranges=np.array([1.0, 0.0, 2.5]))
    assert scan(spectra=np.ones((3, 4), np.float32)) != scan(spectra=np.ones((3, 4)))
    assert scan() != m.Clock(sim_time_ns=0)
    assert m.Odometry(pose=m.Pose2D(0, 0, 0)) != m.Odometry(
        pose=m.Pose2D(0, 0, 0), covariance=np.eye(3)
    )
    with pytest.raises(TypeError):
        hash(scan())


def test_kw_only_constructors():
    with pytest.raises(TypeError):
        m.Clock(5)  # type: ignore[misc]
    assert re.fullmatch(
        r"Clock\(header=Header\(.*\), sim_time_ns=5\)", repr(m.Clock(sim_time_ns=5))
    )


def lidar(**overrides):
    fields = dict(
        header=m.Header(seq=1, stamp_ns=100, frame="lidar"),
        angles=np.array([-np.pi, -np.pi / 2, 0.0, np.pi / 2]),
        ranges=np.array([1.0, np.nan, 0.0, 11.5]),
        range_min=0.12,
        range_max=12.0,
        mount=m.Pose2D(0.1, 0.0, 0.2),
        sensor_id="sim-lidar",
    )
    fields.update(overrides)
    return m.LidarScan(**fields)


def test_lidar_scan_holds_frozen_float64_copies():
    angles = np.array([0, 1, 2], dtype=np.int32)
    s = lidar(angles=angles, ranges=[1.0, 2.0, np.nan])
    angles[0] = 9
    assert s.angles[0] == 0.0 and s.angles.dtype == np.float64 and s.ranges.dtype == np.float64
    assert not s.angles.flags.writeable and not s.ranges.flags.writeable
    assert s.n_beams == 3 and s.range_min == 0.12 and isinstance(s.range_max, float)
    assert m.LidarScan(angles=[], ranges=[], range_min=0, range_max=1).mount == m.Pose2D(0, 0, 0)
    assert lidar() == lidar() and lidar() != lidar(sensor_id="other")
    with pytest.raises(AttributeError):
        s.sensor_id = "x"  # type: ignore[misc]


@pytest.mark.parametrize(
    ("overrides", "pattern"),
    [
        ({"ranges": np.ones(3)}, "ranges: expected 4 beams .as angles., got 3"),
        ({"angles": np.zeros(5)}, "ranges: expected 5 beams .as angles., got 4"),
        ({"ranges": np.array([1.0, -0.5, 1.0, 1.0])}, "ranges: expected finite values >= 0 or NaN"),
        ({"ranges": np.array([1.0, np.inf, 1.0, 1.0])}, "ranges: expected finite values >= 0"),
        (
            {"angles": np.array([0.0, np.nan, 0.0, 0.0])},
            r"angles: expected finite values, got nan at \(1,\)",
        ),
        ({"angles": np.zeros((4, 1))}, r"angles: expected a 1-D array, got shape \(4, 1\)"),
        ({"ranges": np.array(["a"] * 4)}, "ranges: expected dtype kind 'iuf'"),
        ({"range_min": 12.0}, r"range_max: expected a number > range_min \(12.0\), got 12.0"),
        ({"range_min": 13.0}, r"range_max: expected a number > range_min \(13.0\)"),
        ({"range_min": -0.1}, "range_min: expected a number >= 0.0, got -0.1"),
        ({"range_max": float("inf")}, "range_max: expected a finite number, got inf"),
        ({"range_min": "0"}, "range_min: expected a number, got str"),
        ({"mount": (0.0, 0.0, 0.0)}, "mount: expected a Pose2D, got tuple"),
        ({"sensor_id": 3}, "sensor_id: expected a string, got int"),
        ({"header": None}, "header: expected a Header, got NoneType"),
    ],
)
def test_lidar_scan_rejects(overrides, pattern):
    with pytest.raises((ValueError, TypeError), match=pattern):
        lidar(**overrides)
