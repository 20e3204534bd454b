"""Trajectory type, TUM read/write, and timestamp association."""

from __future__ import annotations

import numpy as np
import pytest

from raspectloc_common.errors import TrajectoryError
from raspectloc_common.trajectory import Trajectory, associate, read_tum, write_tum

GOOD_LINE = "1.0 2.0 3.0 0.0 0.0 0.0 0.0 1.0"


def make_traj(n: int = 20, seed: int = 0) -> Trajectory:
    rng = np.random.default_rng(seed)
    stamps = 1.5e9 + np.cumsum(rng.uniform(0.02, 0.05, n))
    poses = np.column_stack([rng.normal(0, 10, n), rng.normal(0, 10, n), rng.uniform(-3, 3, n)])
    return Trajectory(stamps, poses, "synthetic")


class TestTrajectory:
    def test_validation(self):
        with pytest.raises(ValueError, match=r"shape \(3, 3\)"):
            Trajectory([0.0, 1.0, 2.0], np.zeros((2, 3)))
        with pytest.raises(ValueError, match="finite"):
            Trajectory([0.0, 1.0], [[0, 0, 0], [np.nan, 0, 0]])
        with pytest.raises(ValueError, match=r"strictly increasing.*stamps\[1\] = 0\.0"):
            Trajectory([0.0, 0.0], np.zeros((2, 3)))

    def test_copies_read_only_and_wraps_yaw(self):
        poses = np.array([[0.0, 0.0, 4.0]])
        traj = Trajectory([0.0], poses)
        assert poses[0, 2] == 4.0  # input untouched
        assert traj.yaws[0] == pytest.approx(4.0 - 2 * np.pi)
        with pytest.raises(ValueError):
            traj.poses[0, 0] = 1.0

    def test_lengths(self):
        traj = Trajectory([0.0, 1.0, 3.0], [[0, 0, 0], [3, 4, 0], [3, 0, 1]])
        assert len(traj) == 3
        assert traj.duration == 3.0
        np.testing.assert_allclose(traj.cumulative_distance(), [0.0, 5.0, 9.0])
        assert traj.path_length() == pytest.approx(9.0)
        empty = traj.between(10.0, 11.0)
        assert len(empty) == 0 and empty.duration == 0.0 and empty.path_length() == 0.0

    def test_between_subset_interpolate(self):
        traj = Trajectory([0.0, 1.0, 2.0, 3.0], [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
        np.testing.assert_array_equal(traj.between(1.0, 2.5).stamps, [1.0, 2.0])
        np.testing.assert_array_equal(traj.subset([0, 3]).positions[:, 0], [0.0, 3.0])
        mid = traj.interpolate([0.25, 2.5])
        np.testing.assert_allclose(mid.positions[:, 0], [0.25, 2.5])
        with pytest.raises(ValueError, match="t0 <= t1"):
            traj.between(2.0, 1.0)
        with pytest.raises(ValueError, match="outside"):
            traj.interpolate([3.5])


class TestReadTum:
    def test_cvssp_tour0_with_trailing_spaces(self, cvssp_dataset):
        path = cvssp_dataset / "groundtruth" / "tour0.tum"
        assert path.read_text().splitlines()[0].endswith(" ")  # the case some readers reject
        traj = read_tum(path)
        assert len(traj) == 10_674
        np.testing.assert_allclose(traj.poses[0], [37.100, 35.222, 0.367], atol=5e-4)
        assert traj.duration == pytest.approx(356.2, abs=0.1)
        assert traj.path_length() == pytest.approx(110.0, abs=0.5)
        assert traj.name == str(path)

    def test_tolerant_of_whitespace_comments_blank_lines(self, tmp_path):
        path = tmp_path / "t.tum"
        path.write_text(
            "# timestamp tx ty tz qx qy qz qw\n\n"
            "1.0 1 2 0 0 0 0 1   \r\n"
            "  \t\n"
            "2.0\t3 4 0 0 0 0.7071067811865476 0.7071067811865476 \n"
            "   # trailing comment\n"
        )
        traj = read_tum(path)
        np.testing.assert_array_equal(traj.stamps, [1.0, 2.0])
        np.testing.assert_allclose(traj.poses, [[1, 2, 0], [3, 4, np.pi / 2]], atol=1e-15)

    def test_round_trip_full_precision(self, tmp_path):
        traj = make_traj(200)
        path = tmp_path / "out.tum"
        write_tum(path, traj)
        back = read_tum(path)
        np.testing.assert_array_equal(back.stamps, traj.stamps)
        np.testing.assert_array_equal(back.positions, traj.positions)
        np.testing.assert_allclose(back.yaws, traj.yaws, atol=1e-14, rtol=0)
        fields = path.read_text().splitlines()[1].split()
        assert len(fields) == 8 and fields[3] == fields[4] == fields[5] == "0.0"

    def test_write_is_atomic_and_overwrites(self, tmp_path):
        path = tmp_path / "out.tum"
        path.write_text("old contents\n")
        write_tum(path, make_traj(5))
        assert len(read_tum(path)) == 5
        assert sorted(p.name for p in tmp_path.iterdir()) == ["out.tum"]  # no temp file left

    def test_write_error_names_path(self, tmp_path):
        with pytest.raises(TrajectoryError, match="missing/out.tum: cannot write"):
            write_tum(tmp_path / "missing" / "out.tum", make_traj(3))

    @pytest.mark.parametrize(
        ("text", "match"),
        [
            ("", r"t.tum: no poses"),
            ("# only a comment\n\n", r"t.tum: no poses"),
            (f"{GOOD_LINE}\n1 2 3\n", r"t.tum:2: expected 8 fields \(t x y z qx qy qz qw\), got 3"),
            (f"{GOOD_LINE} 9\n", r"t.tum:1: expected 8 fields .* got 9"),
            (f"{GOOD_LINE}\n2.0 2.0 abc 0 0 0 0 1\n", r"t.tum:2: field y is not a number: 'abc'"),
            ("1.0 2.0 3.0 0 0 0 0 nan\n", r"t.tum:1: field qw is not finite: 'nan'"),
            ("1.0 2.0 3.0 0 0 0 0 0\n", r"t.tum:1: quaternion .* all zero"),
            (
                f"# c\n{GOOD_LINE}\n{GOOD_LINE}\n",
                r"t.tum:3: field t = 1\.0 repeats the stamp 1\.0 on line 2",
            ),
            (f"{GOOD_LINE}\n\n0.5 0 0 0 0 0 0 1\n", r"t.tum:3: field t = 0\.5 is before .* line 1"),
        ],
    )
    def test_errors_name_file_line_and_field(self, tmp_path, text, match):
        path = tmp_path / "t.tum"
        path.write_text(text)
        with pytest.raises(TrajectoryError, match=match):
            read_tum(path)

    def test_missing_file(self, tmp_path):
        with pytest.raises(TrajectoryError, match="nope.tum: cannot read"):
            read_tum(tmp_path / "nope.tum")

    def test_warns_when_not_planar(self, tmp_path, caplog):
        path = tmp_path / "t.tum"
        path.write_text("1.0 0 0 0.5 0 0 0 1\n")
        read_tum(path)
        assert "not planar" in caplog.text


def associate_loop(a, b, max_difference, offset=0.0):
    """The documented rule, one stamp at a time."""
    a, b = list(a), [t + offset for t in b]
    b_longer = len(b) > len(a)
    short, long_ = (a, b) if b_longer else (b, a)
    claims: dict[int, tuple[float, int]] = {}
    for i, s in enumerate(short):
        diffs = [abs(t - s) for t in long_]
        j = min(range(len(long_)), key=lambda k: (diffs[k], k))
        if diffs[j] <= max_difference and (j not in claims or diffs[j] < claims[j][0]):
            claims[j] = (diffs[j], i)
    pairs = sorted((i, j) for j, (_, i) in claims.items())
    si = [i for i, _ in pairs]
    li = [j for _, j in pairs]
    return (si, li) if b_longer else (li, si)


class TestAssociate:
    @pytest.mark.parametrize("seed", range(5))
    def test_against_plain_loop(self, seed):
        rng = np.random.default_rng(seed)
        a = np.sort(rng.uniform(0, 10, 80))
        b = np.sort(rng.uniform(0, 10, 50 + 20 * seed))
        ia, ib = associate(a, b, max_difference=0.05, offset=0.01)
        ea, eb = associate_loop(a, b, 0.05, 0.01)
        np.testing.assert_array_equal(ia, ea)
        np.testing.assert_array_equal(ib, eb)
        assert np.all(np.diff(ia) > 0) and np.all(np.diff(ib) > 0)

    def test_against_evo_when_one_to_one(self):
        sync = pytest.importorskip("evo.core.sync")
        rng = np.random.default_rng(1)
        truth = np.arange(0.0, 20.0, 1 / 30)
        est = np.sort(rng.choice(truth, 200, replace=False)) + rng.normal(0, 0.004, 200)
        ms, ml = sync.matching_time_indices(est, truth, 0.02)
        assert len(set(ml)) == len(ml)  # evo's result is one-to-one here
        ia, ib = associate(truth, est, 0.02)
        np.testing.assert_array_equal(ia, ml)
        np.testing.assert_array_equal(ib, ms)

    def test_tie_goes_to_the_earlier_stamp(self):
        ia, ib = associate([0.0, 1.0], [0.5], max_difference=0.5)
        assert ia.tolist() == [0] and ib.tolist() == [0]

    def test_boundary_difference_is_accepted(self):
        ia, _ = associate([0.0, 1.0, 2.0], [1.25], max_difference=0.25)
        assert ia.tolist() == [1]
        ia, _ = associate([0.0, 1.0, 2.0], [1.25], max_difference=0.2)
        assert ia.size == 0

    def test_one_to_one_closest_claimant_wins(self):
        ia, ib = associate([0.0, 0.1, 0.2, 0.3], [0.08, 0.105], max_difference=0.1)
        assert ia.tolist() == [1] and ib.tolist() == [1]

    def test_offset_applies_to_b(self):
        ia, ib = associate([10.0, 11.0, 12.0], [0.0, 1.0], max_difference=0.01, offset=11.0)
        assert ia.tolist() == [1, 2] and ib.tolist() == [0, 1]

    def test_equal_lengths_and_outside_ranges(self):
        ia, ib = associate([0.0, 1.0, 2.0], [1.0, 2.0, 3.0], 0.0)
        assert ia.tolist() == [1, 2] and ib.tolist() == [0, 1]
        ia, ib = associate([0.0, 1.0], [5.0, 6.0])
        assert ia.size == ib.size == 0
        ia, ib = associate([], [1.0])
        assert ia.size == ib.size == 0

    def test_bad_input(self):
        with pytest.raises(ValueError, match="stamps_b must be sorted"):
            associate([0.0, 1.0], [1.0, 0.0])
        with pytest.raises(ValueError, match="max_difference"):
            associate([0.0], [0.0], max_difference=-1.0)
        with pytest.raises(ValueError, match="stamps_a must be a 1-D"):
            associate([[0.0]], [0.0])
