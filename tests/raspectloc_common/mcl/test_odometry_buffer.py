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
