"""Hostile but valid messages through a running localiser (issue 17), shared by
tests/services/test_hostile.py and benchmarks/hostile.py.

``HostileMessages`` draws, seeded, messages of the types the localiser subscribes to and
serves (``ProbeScan`` on probe/scan, ``Odometry`` on odom, ``LidarScan`` on lidar/scan,
``SetPoseRequest`` and ``StatusRequest`` on srv/loc/*) that the codec accepts (each is built
through its validating constructor and encoded by ``raspectloc_common.codec``), with hostile
content: extreme values (+-1e308, denormals, 0, negative where positive is meant, NaN where the
schema lets one through: ranges, temperatures), the largest arrays the size limits allow
(``MAX_BYTES``: a 32 MiB probe scan, a 1 MiB lidar scan), zero-length arrays, stamps at 0, in
1970, in 2200 and at the int64 limit, duplicated and reordered stamps, repeated and reordered
sequence numbers, bearings outside [-pi, pi], a foreign spectral axis. Mismatched array
lengths within one message cannot be built (the constructors refuse them), so that category
is sent as raw payloads the codec must reject (``payloads_rejected_*``).

``HostileRun`` runs an in-process ``LocaliserService`` on a loopback Zenoh router and plays a
simulated corridor run (odometry, lidar and probe scans in stamp order) with the hostile
messages interleaved: hostile odometry between real samples, hostile scans between real
scans (stamped both absurdly and plausibly, between the real scans, so that their values
reach the filter). Scans are paced so the localiser's two-scan ring never overflows (a real
scan lost to a flood would say nothing about validation). It watches every published pose
(finite?), samples the process's RSS and, at the end, accounts for every message: each
decodable one is processed or counted under exactly one rejection reason.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import math
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
import numpy as np
import yaml

from raspectloc_common import codec, keys
from raspectloc_common import messages as m
from raspectloc_common.bus import BusConfig, QueryError, open_session
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.sim.presets import load_preset
from raspectloc_common.sim.scenario import Scenario
from raspectloc_common.spectra import SpectralAxis
from raspectloc_common.trajectory import Trajectory
from services.localiser.feeder import s_to_ns
from services.localiser.params import load_config
from services.localiser.service import LocaliserService

REPO = Path(__file__).resolve().parents[2]
HOTEL = REPO / "maps" / "hotel"
BASE_S = 1_797_000_000.0  # added to every simulated stamp (December 2026): 0 and 1970 lie before it
YEAR_2200_NS = 7_258_118_400 * 10**9
YEAR_1970_NS = 86_400 * 10**9  # 2 January 1970
BIG = 1e308
DENORMAL = 5e-324

SCAN_CATEGORIES = (
    "scan_empty", "scan_stamp_zero", "scan_stamp_1970", "scan_stamp_2200", "scan_stamp_int64",
    "scan_stamps_spread", "scan_duplicate", "scan_reordered", "scan_bearings_huge",
    "scan_bearings_wrapped", "scan_ranges_huge", "scan_ranges_denormal", "scan_ranges_nan",
    "scan_spectra_huge", "scan_spectra_negative", "scan_spectra_denormal", "scan_spectra_zero",
    "scan_spectra_f32_max", "scan_integration_denormal", "scan_integration_huge",
    "scan_laser_huge", "scan_laser_zero", "scan_axis_foreign", "scan_axis_huge",
    "scan_stamps_reversed", "scan_invalid_all", "scan_temperature_nan",
)  # fmt: skip
BIG_SCAN_CATEGORIES = ("scan_max_bins", "scan_max_readings")
ODOM_CATEGORIES = (
    "odom_stamp_zero", "odom_stamp_1970", "odom_stamp_2200", "odom_stamp_int64",
    "odom_duplicate", "odom_reordered", "odom_pose_huge", "odom_pose_negative_huge",
    "odom_yaw_huge", "odom_pose_denormal", "odom_twist_huge", "odom_covariance_huge",
    "odom_jump_far",
)  # fmt: skip
LIDAR_CATEGORIES = (
    "lidar_empty", "lidar_stamp_zero", "lidar_stamp_2200", "lidar_duplicate",
    "lidar_angles_huge", "lidar_ranges_huge", "lidar_range_max_huge", "lidar_range_min_denormal",
    "lidar_mount_huge", "lidar_ranges_nan", "lidar_max_beams",
)  # fmt: skip
REQUEST_CATEGORIES = (
    "set_pose_huge", "set_pose_outside", "set_pose_yaw_huge", "set_pose_sigma_huge",
    "set_pose_sigma_denormal", "status_seq_max",
)  # fmt: skip
RAW_CATEGORIES = ("scan_mismatched_lengths", "odom_wrong_axes", "lidar_mismatched_lengths")


def corridor(
    preset_dir: Path, duration_s: float, seed: int, speed_m_s: float = 0.25
) -> tuple[Scenario, Path]:
    """A run along the hotel corridor (y = 7.5 m from x = 2 m, the map is 40 m long) with a
    10 Hz lidar and 61 probe bearings; (scenario, preset path)."""
    if 2.0 + speed_m_s * duration_s > 39.0:
        raise ValueError(f"duration_s: {duration_s} s at {speed_m_s} m/s leaves the corridor")
    preset = preset_dir / "hostile.yaml"
    preset.write_text("base: paper\nscan:\n  bearings: 61\nlidar:\n  enabled: true\n")
    t = np.arange(0.0, duration_s + 1e-9, 1 / 30)
    poses = np.column_stack([2.0 + speed_m_s * t, np.full_like(t, 7.5), np.zeros_like(t)])
    built = Scenario.build(MaterialMap.load(HOTEL), Trajectory(t, poses), load_preset(preset), seed)
    return built, preset


def _header(rng: np.random.Generator, stamp_ns: int, frame: str) -> m.Header:
    """Sequence numbers: repeated, reordered, 0 and the int64 limit (the localiser ignores them)."""
    seq = int(rng.choice([0, 1, 7, 7, m.INT64_MAX, int(rng.integers(0, 2**40))]))
    return m.Header(seq=seq, stamp_ns=max(0, int(stamp_ns)), frame=frame)


def _with(scan: m.ProbeScan, **changes) -> m.ProbeScan:
    """``scan`` with some fields replaced (through the validating constructor)."""
    fields = {k: getattr(scan, k) for k in ("header", "stamps_ns", "bearings", "ranges",
              "spectra", "has_spectrum", "axis", "integration_time_s", "laser_power_mw",
              "probe_id", "valid", "temperature_c")}  # fmt: skip
    fields.update(changes)
    return m.ProbeScan(**fields)


@dataclass
class Item:
    """One hostile message: its category, key, and either a message, a request (with the
    reply type) or a raw payload (bytes, encoding) the codec must reject."""

    category: str
    key: str
    message: m.Message | None = None
    reply_type: type | None = None
    raw: tuple[bytes, str] | None = None


class HostileMessages:
    """Seeded hostile messages, built around the real messages of the run (``template``s)."""

    def __init__(self, seed: int, big_every: int = 0) -> None:
        self.rng = np.random.default_rng(seed)
        self.big_every = big_every  # a maximal-size message every this many scans (0: never)
        self.drawn: Counter[str] = Counter()

    def odometry(self, last: m.Odometry, next_stamp_ns: int, slot: int, slots: int) -> Item:
        """Hostile odometry sample ``slot`` of ``slots`` to send after ``last`` (the newest
        real one) and before the real sample at ``next_stamp_ns``; plausibly stamped ones get
        increasing stamps between the two."""
        cat = str(self.rng.choice(ODOM_CATEGORIES))
        self.drawn[cat] += 1
        rng, p, stamp = self.rng, last.pose, last.header.stamp_ns
        between = stamp + max(1, (next_stamp_ns - stamp) * (slot + 1) // (slots + 1))
        pose, twist, cov = p, None, None
        if cat == "odom_stamp_zero":
            stamp = 0
        elif cat == "odom_stamp_1970":
            stamp = YEAR_1970_NS
        elif cat == "odom_stamp_2200":
            stamp = YEAR_2200_NS
        elif cat == "odom_stamp_int64":
            stamp = m.INT64_MAX
        elif cat == "odom_reordered":
            stamp -= int(rng.integers(1, 10**8))
        elif cat == "odom_duplicate":
            pass  # same stamp, same pose
        else:
            stamp = between
            big = rng.choice([BIG, 1e200, 1e20])
            if cat == "odom_pose_huge":
                pose = m.Pose2D(big, big, p.yaw)
            elif cat == "odom_pose_negative_huge":
                pose = m.Pose2D(-big, p.y, p.yaw)
            elif cat == "odom_yaw_huge":
                pose = m.Pose2D(p.x, p.y, float(rng.choice([BIG, -BIG, 1e17])))
            elif cat == "odom_pose_denormal":
                pose = m.Pose2D(DENORMAL, -DENORMAL, DENORMAL)
            elif cat == "odom_twist_huge":
                twist = m.Twist2D(BIG, -BIG, BIG)
            elif cat == "odom_covariance_huge":
                cov = np.diag([BIG, BIG, BIG])
            elif cat == "odom_jump_far":  # within the plausible range, far away
                pose = m.Pose2D(p.x + 5e5, p.y - 5e5, p.yaw + 3.0)
        msg = m.Odometry(header=_header(rng, stamp, "odom"), pose=pose, twist=twist,
                         covariance=cov)  # fmt: skip
        return Item(cat, keys.ODOM, msg)

    def scans(self, last: m.ProbeScan, gap: tuple[int, int], index: int) -> list[Item]:
        """Hostile scans to send after the real scan ``last``: one absurd per call and one
        "value" scan stamped plausibly within ``gap`` (ns, after ``last``, before the next real
        scan), and now and then a maximal one."""
        out = []
        for plausible in (False, True):
            cat = str(self.rng.choice(SCAN_CATEGORIES))
            out.append(self._scan(cat, last, gap, plausible))
        if self.big_every and index % self.big_every == 0:
            cat = BIG_SCAN_CATEGORIES[(index // self.big_every) % 2]
            out.append(self._scan(cat, last, gap, True))
        return out

    def _scan(self, cat: str, last: m.ProbeScan, gap: tuple[int, int], plausible: bool) -> Item:
        self.drawn[cat] += 1
        rng, r, n = self.rng, last.n_readings, last.axis.n
        lo, hi = gap
        stamps = np.linspace(lo + (hi - lo) // 3, lo + 2 * (hi - lo) // 3, r).astype(np.int64)
        if not plausible:
            stamps = last.stamps_ns
        changes: dict = {"stamps_ns": stamps}
        if cat == "scan_empty":
            changes = {"stamps_ns": np.zeros(0, np.int64), "bearings": np.zeros(0),
                       "ranges": np.zeros(0), "spectra": np.zeros((0, n)),
                       "has_spectrum": np.zeros(0, bool)}  # fmt: skip
        elif cat == "scan_stamp_zero":
            changes["stamps_ns"] = np.zeros(r, np.int64)
        elif cat == "scan_stamp_1970":
            changes["stamps_ns"] = np.full(r, YEAR_1970_NS)
        elif cat == "scan_stamp_2200":
            changes["stamps_ns"] = np.full(r, YEAR_2200_NS)
        elif cat == "scan_stamp_int64":
            changes["stamps_ns"] = np.full(r, m.INT64_MAX)
        elif cat == "scan_stamps_spread":  # from 1970 up to now: the start predates everything
            changes["stamps_ns"] = np.linspace(0, stamps[-1], r).astype(np.int64)
        elif cat == "scan_duplicate":
            changes["stamps_ns"] = last.stamps_ns
        elif cat == "scan_reordered":
            changes["stamps_ns"] = last.stamps_ns - int(rng.integers(1, 10**9))
        elif cat == "scan_stamps_reversed":
            changes["stamps_ns"] = stamps[::-1].copy()
        elif cat == "scan_bearings_huge":
            changes["bearings"] = rng.choice([BIG, -BIG, 1e17], r)
        elif cat == "scan_bearings_wrapped":  # outside [-pi, pi] but meaning the same angles
            changes["bearings"] = last.bearings + 2 * math.pi * rng.integers(-3, 4, r)
        elif cat == "scan_ranges_huge":
            changes["ranges"] = np.full(r, BIG)
        elif cat == "scan_ranges_denormal":
            changes["ranges"] = np.full(r, DENORMAL)
        elif cat == "scan_ranges_nan":
            changes["ranges"] = np.full(r, np.nan)
        elif cat == "scan_spectra_huge":
            changes["spectra"] = np.full((r, n), BIG)
        elif cat == "scan_spectra_negative":
            changes["spectra"] = np.full((r, n), -BIG)
        elif cat == "scan_spectra_denormal":
            changes["spectra"] = np.full((r, n), DENORMAL)
        elif cat == "scan_spectra_zero":
            changes["spectra"] = np.zeros((r, n))
        elif cat == "scan_spectra_f32_max":
            changes["spectra"] = np.full((r, n), np.finfo(np.float32).max, np.float32)
        elif cat == "scan_integration_denormal":
            changes["integration_time_s"] = DENORMAL
        elif cat == "scan_integration_huge":
            changes["integration_time_s"] = BIG
        elif cat == "scan_laser_huge":
            changes["laser_power_mw"] = BIG
        elif cat == "scan_laser_zero":
            changes["laser_power_mw"] = 0.0
        elif cat == "scan_axis_foreign":  # 2 bins, somewhere else
            changes |= {"axis": SpectralAxis(np.array([1e5, 1e5 + 1])), "spectra": np.ones((r, 2))}
        elif cat == "scan_axis_huge":
            changes |= {"axis": SpectralAxis(np.array([-BIG, BIG])), "spectra": np.ones((r, 2))}
        elif cat == "scan_invalid_all":
            changes["valid"] = np.zeros(r, bool)
        elif cat == "scan_temperature_nan":
            changes["temperature_c"] = np.full(r, np.nan)
        elif cat == "scan_max_bins":  # the 32 MiB limit spent on spectral bins
            bins = (m.ProbeScan.MAX_BYTES - 64 * 1024) // (8 * (r + 1))
            axis = SpectralAxis(np.linspace(last.axis.min, last.axis.max, bins))
            changes |= {"axis": axis, "spectra": np.ones((r, bins))}
        elif cat == "scan_max_readings":  # ... and on readings (2 bins each: 41 bytes)
            k = (m.ProbeScan.MAX_BYTES - 64 * 1024) // 41
            changes = {"stamps_ns": np.linspace(lo + 1, hi - 1, k).astype(np.int64),
                       "bearings": rng.uniform(-math.pi, math.pi, k), "ranges": np.full(k, 0.5),
                       "spectra": np.ones((k, 2)), "has_spectrum": np.ones(k, bool),
                       "axis": SpectralAxis(np.array([500.0, 501.0]))}  # fmt: skip
        end = int(np.max(changes["stamps_ns"])) if len(changes["stamps_ns"]) else 0
        changes["header"] = _header(rng, end, "robot")
        return Item(cat, keys.PROBE_SCAN, _with(last, **changes))

    def lidar(self, last: m.LidarScan, gap: tuple[int, int]) -> Item:
        """A hostile lidar scan after the real ``last`` (plausible stamps within ``gap``)."""
        cat = str(self.rng.choice(LIDAR_CATEGORIES))
        self.drawn[cat] += 1
        rng, b = self.rng, last.n_beams
        stamp = (gap[0] + gap[1]) // 2
        f = {"angles": last.angles, "ranges": last.ranges, "range_min": last.range_min,
             "range_max": last.range_max, "mount": last.mount,
             "sensor_id": last.sensor_id}  # fmt: skip
        if cat == "lidar_empty":
            f |= {"angles": np.zeros(0), "ranges": np.zeros(0)}
        elif cat == "lidar_stamp_zero":
            stamp = 0
        elif cat == "lidar_stamp_2200":
            stamp = YEAR_2200_NS
        elif cat == "lidar_duplicate":
            stamp = last.header.stamp_ns
        elif cat == "lidar_angles_huge":
            f["angles"] = rng.choice([BIG, -BIG], b)
        elif cat == "lidar_ranges_huge":
            f["ranges"] = np.full(b, BIG)
        elif cat == "lidar_range_max_huge":
            f |= {"range_max": BIG, "ranges": np.full(b, 1e300)}
        elif cat == "lidar_range_min_denormal":
            f |= {"range_min": DENORMAL, "ranges": np.full(b, DENORMAL)}
        elif cat == "lidar_mount_huge":
            f["mount"] = m.Pose2D(BIG, -BIG, BIG)
        elif cat == "lidar_ranges_nan":
            f["ranges"] = np.full(b, np.nan)
        elif cat == "lidar_max_beams":  # the 1 MiB limit: 16 bytes per beam
            k = (m.LidarScan.MAX_BYTES - 4096) // 16
            f |= {"angles": np.linspace(-math.pi, math.pi, k), "ranges": np.full(k, 3.0)}
        msg = m.LidarScan(header=_header(rng, stamp, "lidar"), **f)
        return Item(cat, keys.LIDAR_SCAN, msg)

    def request(self) -> Item:
        """A hostile request the localiser must refuse (or, a status request, answer)."""
        cat = str(self.rng.choice(REQUEST_CATEGORIES))
        self.drawn[cat] += 1
        cov = np.eye(3) * 0.01
        pose = m.Pose2D(5.0, 7.5, 0.0)
        if cat == "status_seq_max":
            return Item(cat, keys.SRV_LOC_STATUS, m.StatusRequest(header=_header(self.rng, 0, "")),
                        reply_type=m.StatusReply)  # fmt: skip
        if cat == "set_pose_huge":
            pose = m.Pose2D(BIG, -BIG, 0.0)
        elif cat == "set_pose_outside":
            pose = m.Pose2D(-1e6, 1e6, 0.0)
        elif cat == "set_pose_yaw_huge":
            pose = m.Pose2D(5.0, 7.5, BIG)
        elif cat == "set_pose_sigma_huge":
            cov = np.diag([BIG, BIG, BIG])
        elif cat == "set_pose_sigma_denormal":
            cov = np.diag([DENORMAL, DENORMAL, BIG])
        msg = m.SetPoseRequest(pose=pose, covariance=cov)
        return Item(cat, keys.SRV_LOC_SET_POSE, msg, reply_type=m.Ack)

    def raw(self, scan: m.ProbeScan, odom: m.Odometry, lidar: m.LidarScan) -> Item:
        """Arrays of mismatched lengths (or a pose on the wrong axes) within one message: no
        constructor builds these, so they are edited into a valid payload; the codec refuses."""
        cat = str(self.rng.choice(RAW_CATEGORIES))
        self.drawn[cat] += 1
        msg, key, edit = {
            "scan_mismatched_lengths": (scan, keys.PROBE_SCAN, ("bearings", scan.bearings[:-1])),
            "odom_wrong_axes": (odom, keys.ODOM, ("pose", [1.0, 2.0, 3.0, 4.0])),
            "lidar_mismatched_lengths": (lidar, keys.LIDAR_SCAN, ("ranges", lidar.ranges[:3])),
        }[cat]
        doc = msgpack.unpackb(codec.encode(msg), raw=False)
        name, value = edit
        if isinstance(value, np.ndarray):
            value = {"dtype": "<f8", "shape": [len(value)], "data": value.astype("<f8").tobytes()}
        doc["body"][name] = value
        data = msgpack.packb(doc, use_bin_type=True)
        try:
            codec.decode(data, type(msg))
        except Exception:
            return Item(cat, key, raw=(data, msg.ENCODING))
        raise AssertionError(f"{cat}: the edited payload still decodes")


@dataclass(frozen=True)
class Rates:
    """Hostile messages per real one while the hostile part of the run lasts."""

    odom: int = 2
    """Per real odometry sample (50 Hz in the paper preset)."""
    lidar: int = 2
    """Per real lidar scan (10 Hz)."""
    scans: int = 6
    """Per real probe scan (5 Hz; sent in pairs, each pair accounted for before the next)."""
    requests: int = 1
    """srv/loc/* requests per real probe scan."""
    raw: int = 2
    """Payloads with mismatched arrays (the codec refuses them) per real probe scan."""

    @property
    def total_per_scan(self) -> float:
        return 10 * self.odom + 2 * self.lidar + self.scans + self.requests + self.raw


@dataclass
class Outcome:
    """What a hostile run measured."""

    sent: Counter = field(default_factory=Counter)
    """Hostile messages sent, by category."""
    normal: Counter = field(default_factory=Counter)
    """Normal-run messages sent, by key."""
    counters: dict = field(default_factory=dict)
    """The localiser's diagnostics counters at the end."""
    refused: Counter = field(default_factory=Counter)
    """Requests refused, by category."""
    answered: Counter = field(default_factory=Counter)
    """Requests answered with success, by category."""
    poses: int = 0
    poses_non_finite: int = 0
    rss_mb: list = field(default_factory=list)
    """(messages sent so far, RSS [MiB]) samples."""
    final_error_m: float = math.nan
    final_converged: bool = False
    seconds: float = 0.0
    thread_alive: bool = True
    crashed: str | None = None


def rss_mb() -> float:
    """This process's resident set size [MiB] (Linux /proc), after handing freed heap pages
    back to the system: the localiser runs in the test's own process, whose allocator otherwise
    keeps the pages of every maximal (32 MiB) scan freed so far, and of earlier tests, so the
    figure would measure fragmentation rather than what the localiser holds (a long pytest run
    saw 122 MiB of such growth)."""
    gc.collect()
    if _LIBC is not None:
        _LIBC.malloc_trim(0)
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20


def _libc():
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.malloc_trim  # glibc only  # noqa: B018
    except (OSError, AttributeError):
        return None
    return libc


_LIBC = _libc()


class HostileRun:
    """An in-process localiser on a loopback router, fed the corridor run and hostile messages."""

    def __init__(self, built: Scenario, preset: Path, tmp: Path, seed: int, endpoint: str,
                 root: str, particles: int = 150) -> None:  # fmt: skip
        self.built, self.seed = built, seed
        self.endpoint, self.root = endpoint, root
        body = {
            "map": str(HOTEL), "preset": str(preset), "seed": seed,
            "filter": {"particles": particles, "eps_range": 0.5, "eps_material": 0.5},
            "initial": {"mode": "gaussian", "pose": [2.0, 7.5, 0.0], "sigma": [0.2, 0.2, 0.1]},
            "odometry_timeout_s": 0.5, "particles_rate_hz": 0.0, "diagnostics_period_s": 0.5,
        }  # fmt: skip
        cfg = tmp / "hostile-localiser.yaml"
        bus = {"mode": "client", "connect": [endpoint], "root": root}
        cfg.write_text(yaml.safe_dump({"bus": bus, "localiser": body}, sort_keys=False))
        self.config = load_config(cfg)
        self._poses_lock = threading.Lock()
        # Each published pose as (stamp_ns, x, y, finite, from_update, converged): a compact
        # row, so that the test side's memory hardly adds to the RSS measured.
        self.poses: list[tuple[int, float, float, bool, bool, bool]] = []

    # -- the normal run -------------------------------------------------------------------
    def _scan(self, i: int) -> m.ProbeScan:
        r = self.built.scan(i)
        has = np.asarray(r.has_spectrum, dtype=bool)
        stamps = np.array([s_to_ns(t + BASE_S) for t in r.stamps], dtype=np.int64)
        return m.ProbeScan(
            header=m.Header(seq=i, stamp_ns=int(stamps.max()), frame="robot"),
            stamps_ns=stamps, bearings=r.bearings, ranges=r.ranges,
            spectra=np.where(has[:, None], np.nan_to_num(r.spectra), 0.0), has_spectrum=has,
            axis=r.axis, integration_time_s=0.01, laser_power_mw=100.0, probe_id="sim",
        )  # fmt: skip

    def _odom(self, j: int) -> m.Odometry:
        o = self.built.odometry
        return m.Odometry(header=m.Header(seq=j, stamp_ns=s_to_ns(o.stamps[j] + BASE_S),
                          frame="odom"), pose=m.Pose2D(*map(float, o.poses[j])))  # fmt: skip

    def _lidar(self, k: int) -> m.LidarScan:
        r, lidar = self.built.lidar_scan(k), self.built.preset.lidar
        return m.LidarScan(
            header=m.Header(seq=k, stamp_ns=s_to_ns(r.stamp + BASE_S), frame="lidar"),
            angles=r.angles, ranges=r.ranges, range_min=lidar.range_min_m,
            range_max=lidar.max_range_m, mount=m.Pose2D(*lidar.mount), sensor_id="sim-lidar",
        )  # fmt: skip

    def _on_pose(self, msg: m.PoseEstimate) -> None:
        with self._poses_lock:
            self.poses.append((msg.header.stamp_ns, msg.pose.x, msg.pose.y, _finite_pose(msg),
                               msg.from_update, msg.converged))  # fmt: skip

    def run(self, rates: Rates, stop_hostile_s: float, big_every: int = 0,
            rss_every: int = 500) -> Outcome:  # fmt: skip
        """Play the run with hostile messages at ``rates`` until ``stop_hostile_s`` of run
        time, then the rest of the run clean; a maximal-size scan every ``big_every`` real
        scans (0: none)."""
        out = Outcome()
        gen = HostileMessages(self.seed, big_every)
        service = LocaliserService(self.config)
        stop, ready = threading.Event(), threading.Event()
        errors: list[BaseException] = []

        def serve() -> None:
            try:
                service.run(stop, ready.set)
            except BaseException as err:  # a crash is a finding: reported, not swallowed
                errors.append(err)
                ready.set()

        thread = threading.Thread(target=serve, daemon=True, name="hostile-localiser")
        self._thread, self._errors = thread, errors
        started = time.perf_counter()
        router_cfg = BusConfig(mode="router", listen=(self.endpoint,), root=self.root)
        with open_session(router_cfg) as bus:
            bus.subscribe(keys.LOC_POSE, m.PoseEstimate, self._on_pose)
            thread.start()
            assert ready.wait(60.0), "the localiser did not start"
            assert bus.wait_alive("localiser", 30.0), "no localiser health token"
            _wait_status(bus)
            try:
                self._play(bus, service, gen, out, rates, stop_hostile_s, rss_every)
            finally:
                out.counters = dict(service._diagnostic_counters())
                stop.set()
                thread.join(30.0)
                out.thread_alive = thread.is_alive()
        out.crashed = repr(errors[0]) if errors else None
        out.seconds = time.perf_counter() - started
        with self._poses_lock:
            poses = list(self.poses)
        out.poses = len(poses)
        out.poses_non_finite = sum(not p[3] for p in poses)
        self._final(poses, out)
        return out

    def _play(self, bus, service, gen, out, rates, stop_hostile_s, rss_every) -> None:
        built = self.built
        odom_t, lidar_t = built.odometry.stamps, built.lidar_stamps
        j = k = 0
        last_odom = last_lidar = None
        next_rss = 0
        for i in range(len(built)):
            t_end = built.schedule.stamps[i].max()
            hostile = t_end < stop_hostile_s
            while j < len(odom_t) and odom_t[j] <= t_end + 0.05:
                last_odom = self._odom(j)
                bus.publish(keys.ODOM, last_odom, block=True)
                out.normal["odom"] += 1
                nxt = s_to_ns(odom_t[j + 1] + BASE_S) if j + 1 < len(odom_t) else 0
                for slot in range(rates.odom if hostile and nxt else 0):
                    item = gen.odometry(last_odom, nxt, slot, rates.odom)
                    bus.publish(item.key, item.message, block=True)
                    out.sent[item.category] += 1
                j += 1
            while k < len(lidar_t) and lidar_t[k] <= t_end:
                last_lidar = self._lidar(k)
                bus.publish(keys.LIDAR_SCAN, last_lidar, block=True)
                out.normal["lidar"] += 1
                nxt = s_to_ns(lidar_t[k + 1] + BASE_S) if k + 1 < len(lidar_t) else 0
                for _ in range(rates.lidar if hostile and nxt else 0):
                    item = gen.lidar(last_lidar, (last_lidar.header.stamp_ns, nxt))
                    bus.publish(item.key, item.message, block=True)
                    out.sent[item.category] += 1
                k += 1
            scan = self._scan(i)
            if hostile and i > 0 and last_odom is not None and last_lidar is not None:
                prev = self._scan(i - 1)
                gap = (int(prev.stamps_ns.max()), int(scan.stamps_ns.min()))
                self._hostile_scans(bus, service, gen, out, prev, gap, i, rates.scans)
                for _ in range(rates.requests):
                    self._request(bus, gen.request(), out)
                for _ in range(rates.raw):
                    item = gen.raw(prev, last_odom, last_lidar)
                    bus.raw_publisher(item.key, item.raw[1]).put(item.raw[0])
                    out.sent[item.category] += 1
            bus.publish(keys.PROBE_SCAN, scan, block=True)
            out.normal["scan"] += 1
            self._wait(service, out)
            sent = sum(out.sent.values())
            if sent >= next_rss:
                out.rss_mb.append((sent, round(rss_mb(), 1)))
                next_rss = sent + rss_every
        out.rss_mb.append((sum(out.sent.values()), round(rss_mb(), 1)))
        # the last scan's update (and its pose) out, the odometry drained, the counters settled
        self._wait(service, out)
        _settle(service, out.normal["odom"] + _sent_of(out, "odom_"), self._thread)

    def _hostile_scans(self, bus, service, gen, out, prev, gap, i, count) -> None:
        """About ``count`` hostile scans in pairs (the ring holds 2), each pair accounted for
        before the next goes out."""
        for _ in range(max(1, count // 2)):
            for item in gen.scans(prev, gap, i):
                bus.publish(item.key, item.message, block=True)
                out.sent[item.category] += 1
            self._wait(service, out)
            i = -1  # at most one maximal scan per real scan

    def _wait(self, service: LocaliserService, out: Outcome) -> None:
        if not self._thread.is_alive():
            raise AssertionError(f"the localiser's thread ended: {self._errors}")
        _wait_accounted(service, out.normal["scan"] + _sent_scans(out), self._thread)

    def _request(self, bus, item: Item, out: Outcome) -> None:
        out.sent[item.category] += 1
        try:
            bus.query(item.key, item.message, item.reply_type, timeout=5.0)
        except QueryError as err:
            out.refused[f"{item.category}:{err.code}"] += 1
        else:
            out.answered[item.category] += 1

    def _final(self, poses: list[tuple], out: Outcome) -> None:
        updates = [p for p in poses if p[4]]
        if not updates:
            return
        stamp_ns, x, y, _, _, converged = max(updates)
        truth = self.built.truth
        t = stamp_ns / 1e9 - BASE_S
        tx, ty = (np.interp(t, truth.stamps, truth.poses[:, c]) for c in (0, 1))
        out.final_error_m = float(math.hypot(x - tx, y - ty))
        out.final_converged = bool(converged)


def _sent_of(out: Outcome, prefix: str) -> int:
    """Decodable hostile messages sent of the categories starting with ``prefix``."""
    return sum(v for c, v in out.sent.items() if c.startswith(prefix) and c not in RAW_CATEGORIES)


def _sent_scans(out: Outcome) -> int:
    return _sent_of(out, "scan_")


def _settle(service: LocaliserService, odometry: int, thread, timeout: float = 10.0) -> None:
    """Until the localiser has taken all ``odometry`` samples sent (accepted or rejected)."""
    end = time.monotonic() + timeout
    feeder = service.feeder
    while feeder.received + feeder.rejected < odometry and thread.is_alive():
        if time.monotonic() > end:
            raise AssertionError(f"odometry: {odometry} sent, {feeder.received} accepted, "
                                 f"{feeder.rejected} rejected after {timeout} s")  # fmt: skip
        time.sleep(0.005)


def scan_outcomes(service: LocaliserService) -> int:
    """Scans the localiser has finished with: processed, rejected or dropped (any reason)."""
    c = service.counts
    done = c["scans_processed"] + c["scans_dropped_odometry"] + service._scans.dropped
    return done + sum(v for k, v in c.items() if k.startswith("scans_rejected_"))


def _wait_accounted(service: LocaliserService, expected: int, thread: threading.Thread,
                    timeout: float = 30.0) -> None:  # fmt: skip
    """Until the localiser has received ``expected`` decodable scans and finished with each."""
    end = time.monotonic() + timeout
    sub = service._subs["scan"]
    while True:
        received = sub.counters()["received"]
        if received >= expected and scan_outcomes(service) >= received:
            return
        if time.monotonic() > end or not thread.is_alive():
            raise AssertionError(
                f"scans not accounted for in {timeout} s: {expected} sent, {received} "
                f"received, {scan_outcomes(service)} finished (localiser thread alive: "
                f"{thread.is_alive()})"
            )
        time.sleep(0.001)


def _wait_status(bus) -> None:
    end = time.monotonic() + 20.0
    while True:
        try:
            bus.query(keys.SRV_LOC_STATUS, m.StatusRequest(), m.StatusReply, 1.0)
            return
        except QueryError:
            if time.monotonic() > end:
                raise


def _finite_pose(p: m.PoseEstimate) -> bool:
    return bool(np.all(np.isfinite([p.pose.x, p.pose.y, p.pose.yaw]))
                and np.all(np.isfinite(p.covariance)))  # fmt: skip
