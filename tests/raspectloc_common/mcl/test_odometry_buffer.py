import numpy as np
import pytest

from raspectloc_common.mcl.odometry_buffer import OdometryBuffer


def test_interpolates_short_way_round_the_yaw():
    buf = OdometryBuffer()
    buf.add([0.0, 1.0], np.array([[0, 0, np.pi - 0.1], [1, 2, -np.pi + 0.1]]))
    mid = buf.at([0.5])[0]
    np.testing.assert_allclose(mid[:2], [0.5, 1.0])
    assert abs(abs(mid[2]) - np.pi) < 1e-9


def test_rejects_stale_or_unordered_and_outside_span():
    buf = OdometryBuffer()
    buf.add([0.0, 1.0], np.zeros((2, 3)))
    with pytest.raises(ValueError, match="increase"):
        buf.add([0.5], np.zeros((1, 3)))
    with pytest.raises(ValueError, match="outside"):
        buf.at([2.0])
    assert not buf.covers([1.5])
    with pytest.raises(ValueError, match="finite"):
        buf.add([2.0], np.array([[np.nan, 0, 0]]))


def test_horizon_drops_old_samples():
    buf = OdometryBuffer(horizon_s=1.0)
    t = np.arange(0, 10, 0.1)
    buf.add(t, np.zeros((t.size, 3)))
    lo, hi = buf.span
    assert hi == pytest.approx(9.9) and lo >= 8.89


def test_a_long_stream_keeps_its_horizon_and_interpolates_as_numpy():
    """Thousands of messages of one to five samples (the buffers grow and compact many times):
    after each, the span is the horizon's (or the newest two), and poses between samples are
    numpy's interpolation of the whole history with the yaw unwrapped by np.unwrap."""
    rng = np.random.default_rng(7)
    buf = OdometryBuffer(horizon_s=2.0)
    stamps = np.cumsum(rng.uniform(0.005, 0.05, 6000))
    poses = np.column_stack([np.cumsum(rng.normal(0, 0.01, 6000)),
                             np.cumsum(rng.normal(0, 0.01, 6000)),
                             (np.cumsum(rng.normal(0, 0.3, 6000)) + np.pi) % (2 * np.pi) - np.pi])  # fmt: skip
    sizes = rng.integers(1, 6, 6000)
    ends = np.minimum(np.cumsum(sizes), stamps.size)
    yaw = np.unwrap(poses[:, 2])
    start = 0
    for end in ends[np.r_[True, np.diff(ends) > 0]]:
        buf.add(stamps[start:end], poses[start:end])
        start = end
        held = stamps[:end][stamps[:end] >= stamps[end - 1] - 2.0]
        oldest = min(held[0], stamps[max(end - 2, 0)])
        assert buf.span == (oldest, stamps[end - 1])
        if end % 97 == 0:
            lo, hi = buf.span
            at = rng.uniform(lo, hi, 5)
            expect = np.column_stack([np.interp(at, stamps[:end], poses[:end, 0]),
                                      np.interp(at, stamps[:end], poses[:end, 1]),
                                      np.interp(at, stamps[:end], yaw[:end])])  # fmt: skip
            got = buf.at(at)
            np.testing.assert_allclose(got[:, :2], expect[:, :2], rtol=0, atol=1e-12)
            dyaw = (got[:, 2] - expect[:, 2] + np.pi) % (2 * np.pi) - np.pi
            np.testing.assert_allclose(dyaw, 0.0, atol=1e-9)
    assert len(buf) < 200
