"""The material-aware Monte-Carlo localiser.

``MaterialMcl`` holds the particles (x, y, yaw) and their weights as arrays and runs, per scan:
gating on odometry -> motion update -> preprocessing and spectral matching (once per reading,
against the M library spectra) -> sensor models -> log-weight update -> estimate -> resampling
(when the effective sample size drops) with optional augmented-MCL injection. It knows nothing
of Zenoh: the offline runner and the localiser service feed it the same way.

Inputs besides probe scans: odometry (``add_odometry``) and lidar scans (``add_lidar``, the
range model's input when ``range_source`` allows, see ``lidar``). With ``accumulate_readings``
the readings of gated scans wait in a bounded buffer (``readings``) and join the next update.
Sensor mounts (``probe_mount``, ``lidar_mount``) place every ray at the sensor (``observation``).
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from raspectloc_common.geometry import relative, wrap_angle
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.mcl import _kernels
from raspectloc_common.mcl.annealing import anneal, gaussian_log_prior
from raspectloc_common.mcl.estimate import (
    ConvergenceParams,
    ModeAnalysis,
    PoseEstimate,
    analyse_modes,
    weighted_estimate,
)
from raspectloc_common.mcl.lidar import LidarQueue, LidarSweep
from raspectloc_common.mcl.motion import OdometryMotionModel
from raspectloc_common.mcl.observation import Observation, sensor_offsets
from raspectloc_common.mcl.odometry_buffer import OdometryBuffer
from raspectloc_common.mcl.panorama import PanoramaCache
from raspectloc_common.mcl.params import FilterParams
from raspectloc_common.mcl.readings import Readings, ReadingsBuffer
from raspectloc_common.mcl.resampling import (
    effective_sample_size,
    kld_resample,
    low_variance_resample,
    normalise_log_weights,
)
from raspectloc_common.mcl.sensors import (
    MaterialBeamModel,
    MaterialLabelModel,
    MaterialLikelihoodFieldModel,
    RangeBeamModel,
    RangeLikelihoodFieldModel,
    ScanGeometry,
)
from raspectloc_common.mcl.weighting import combine, combine_categorical, finish, reading_terms
from raspectloc_common.similarity import Similarity
from raspectloc_common.spectra import Preprocessor, signal_rows

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Scan:
    """One probe scan as the engine takes it.

    stamps : (R,) [s] acquisition time of each reading; bearings : (R,) [rad, robot frame];
    ranges : (R,) [m], NaN where none; counts : (R, n) raw spectra on the map's axis (rows of
    readings without a spectrum are ignored); has_spectrum : (R,) bool.
    laser_on : False when the scan was taken with the laser off: no reading carries material
    evidence (a missing spectrum then says nothing about what the beam hit).
    valid : (R,) bool or None; False for a reading flagged bad (saturated, driver fault): no
    material evidence either. In both cases the reading's range, if any, still counts.
    """

    stamps: np.ndarray
    bearings: np.ndarray
    ranges: np.ndarray
    counts: np.ndarray
    has_spectrum: np.ndarray
    laser_on: bool = True
    valid: np.ndarray | None = None

    @property
    def stamp(self) -> float:
        """Reference stamp of the scan: its latest reading [s]."""
        return float(np.max(self.stamps))


@dataclass(frozen=True)
class UpdateResult:
    """What one filter update did; ``estimate`` is ``modes.estimate`` (the heaviest cluster's
    mean and covariance), ``modes.converged`` whether the set has one tight mode."""

    stamp: float
    estimate: PoseEstimate
    particles: int
    ess: float
    resampled: bool
    injected: int
    recovered: bool
    modes: ModeAnalysis


class MaterialMcl:
    """Particle filter over ``grid_map``; ``seed`` makes every run bit-for-bit repeatable;
    ``convergence`` sets the clustering of the estimate and when the set counts as converged."""

    def __init__(
        self,
        grid_map: MaterialMap,
        params: FilterParams,
        preprocessor: Preprocessor,
        seed: int | np.random.SeedSequence = 0,
        convergence: ConvergenceParams | None = None,
    ):
        self.map = grid_map
        self.params = params
        if params.threads:
            _kernels.use_threads(params.threads)
        self.convergence = convergence or ConvergenceParams()
        self.preprocessor = preprocessor
        self.rng = np.random.default_rng(seed)
        self.motion = OdometryMotionModel(params.motion)
        # A writable copy: numba compiles read-only and writable arrays separately, and every
        # observation later is writable, so this keeps it to one compilation.
        library = preprocessor.apply(np.array(grid_map.spectra))
        self.similarity = Similarity(params.function, library, grid_map.axis, params.similarity)
        cache_bytes = int(params.panorama_cache_mb * 1e6)
        self.cache = PanoramaCache(grid_map, params.panorama_bins, params.max_range, cache_bytes)
        self.range_model = self._range_model(params.max_range) if params.uses_range else None
        # The lidar's own range model and panoramas (its range is not the probe's).
        self.lidar_range_model = (
            self._range_model(params.lidar_max_range) if params.uses_lidar else None
        )
        self.lidar_cache = (
            PanoramaCache(grid_map, params.panorama_bins, params.lidar_max_range, cache_bytes)
            if params.uses_lidar and params.range_model == "beam"
            else self.cache
        )
        self.lidar = LidarQueue(
            params.lidar_beams, params.lidar_max_range, params.lidar_max_age_s, params.lidar_mount
        )
        self.readings = ReadingsBuffer(
            params.buffer_max_readings, min(params.buffer_max_age_s, params.odometry_buffer_s)
        )
        self.material_model = self._material_model() if params.uses_material else None
        self.odometry = OdometryBuffer(params.odometry_buffer_s)
        # The free cells by linear index (row * W + col, row-major as free_cells() lists them),
        # int32: a quarter of free_cells()'s (K, 2) int64, 8.7 of 11.6 MB on CVSSP.
        self._free_linear = np.flatnonzero(grid_map.free).astype(np.int32)
        if self._free_linear.size == 0:
            raise ValueError(f"map {grid_map.source}: has no free cell to put particles in")
        self.poses = np.empty((0, 3))
        self.log_weights = np.empty(0)
        self._last_odom: np.ndarray | None = None
        # Log prior of a fresh initialisation, until the first update has used it.
        self._prior: Callable[[np.ndarray], np.ndarray] | None = None
        self._log_w_slow: float | None = None
        self._log_w_fast: float | None = None
        self.counters: Counter[str] = Counter()
        self.timing: Counter[str] = Counter()
        self.progress: Callable[[], None] | None = None
        """Called before every evaluation of the particles' likelihood (one per plain update,
        one per stage and Metropolis step of a tempered one), so that a caller's loop watchdog
        sees a long update advance rather than hang (the service's; tests/services)."""

    def warm_up(self) -> None:
        """Run every compiled kernel this configuration uses once, on a throwaway scan.

        numba compiles a kernel on its first call (seconds on a fresh machine, then cached on
        disk, and still a few milliseconds to load per process); a service calls this before
        it declares itself ready, so the first real scan is not late. numba specialises on
        each argument's layout and read-only flag (``match_readings`` makes a scan's readings
        writable, so one form each), and some kernels switch to a parallel form above a size
        (``_kernels.PARALLEL_MIN`` particles, ``CELLS_PARALLEL_MIN`` sensor poses): the
        throwaway particles and readings are enough for every form. The particles, weights,
        odometry, random stream and counters are left as they were
        (tests/services/localiser/test_warm_up.py checks that the first real updates then meet
        no kernel form it has not loaded).
        """
        counters = Counter(self.counters)
        scratch = np.random.default_rng(0)  # the filter's own stream is not drawn from
        library = self.preprocessor.apply(np.array(self.map.spectra[:1]))  # writable, as scans are
        signal_rows(library)
        if self.params.uses_material:
            self.similarity.likelihood(library, validate=False)
        cell = self.map.cell_to_world(self._free_cells_at(np.array([0])))[0]
        n = max(self.poses.shape[0], self.params.particles, _kernels.PARALLEL_MIN)
        # All at one cell: one panorama cast, and the sums shared as a converged cloud's are.
        poses = np.tile([cell[0], cell[1], 0.0], (n, 1))
        poses[1::2, 2] = 1.0
        threads = _kernels.numba.get_num_threads() if _kernels.available else 1
        # Two readings, and enough for the rotating probe's cell listing on every thread.
        for r in sorted({2, -(-threads * _kernels.CELLS_PARALLEL_MIN // n)}):
            for motion in (np.zeros((r, 3)), np.linspace([0.0, 0.0, 0.0], [0.01, 0.0, 0.0], r)):
                self._warm_likelihood(poses, motion)
        for count in (2, n):  # the serial and the parallel motion kernels
            self.motion.sample(poses[:count], poses[0], poses[0] + [0.01, 0.0, 0.01], scratch)
        weights = np.full(n, 1.0 / n)
        analyse_modes(poses, weights, self.convergence)
        if self.params.kld is not None:
            kld_resample(poses, weights, self.params.kld, scratch)
        low_variance_resample(weights, n, scratch)
        self.counters.clear()
        self.counters.update(counters)

    def _warm_likelihood(self, poses: np.ndarray, motion: np.ndarray) -> None:
        """One likelihood evaluation (and the lidar's) on throwaway readings taken at
        ``motion`` (R, 3) (warm_up)."""
        r = motion.shape[0]
        bearings, ranges = np.linspace(0.0, 1.0, r), np.linspace(1.0, 2.0, r)
        ranges[-1] = np.nan
        obs = Observation(
            offsets=sensor_offsets(motion, self.params.probe_frame), bearings=bearings,
            ranges=ranges, has_spectrum=np.arange(r) % 2 == 0,
            material_likelihood=np.full((r, self.similarity.m), 0.5),
        )  # fmt: skip
        self._log_likelihood(poses, obs)
        if self.lidar_range_model is not None:
            sweep = LidarSweep(0.0, bearings, ranges)
            self._log_likelihood(poses, obs, self.lidar.observation(sweep, motion[-1]))

    # -- initialisation -------------------------------------------------------------------
    def initialise_gaussian(
        self, mean: np.ndarray, sigma: np.ndarray, odometry: np.ndarray | None = None
    ) -> None:
        """Particles ~ N(mean, diag(sigma^2)); mean (3,) [m, m, rad], sigma (3,).

        ``odometry`` (3,): the odometry pose at the instant ``mean`` refers to; the first
        update then moves the particles by the odometry travelled since (a pose carried to the
        newest odometry sample, or given while the robot drives). None: from the first update's
        own odometry (the robot has not moved since ``mean`` was true)."""
        mean = np.asarray(mean, dtype=np.float64)
        sigma = np.asarray(sigma, dtype=np.float64)
        if mean.shape != (3,) or sigma.shape != (3,) or np.any(sigma < 0):
            raise ValueError(
                f"mean and sigma: expected shape (3,) with sigma >= 0, got {mean}, {sigma}"
            )
        n = self.params.particles if self.params.kld is None else self.params.kld.max_particles
        poses = mean + self.rng.standard_normal((n, 3)) * sigma
        poses[:, 2] = wrap_angle(poses[:, 2])
        self._set_particles(poses)
        if odometry is not None:
            odometry = np.asarray(odometry, dtype=np.float64)
            if odometry.shape != (3,) or not np.all(np.isfinite(odometry)):
                raise ValueError(f"odometry: expected a finite (x, y, yaw), got {odometry}")
            self._last_odom = odometry.copy()
        self._prior = gaussian_log_prior(mean, np.maximum(sigma, 1e-6))

    def initialise_global(self) -> None:
        """Particles uniform over free space and heading (global localisation)."""
        n = self.params.particles if self.params.kld is None else self.params.kld.max_particles
        self._set_particles(self._uniform_free(n))
        free = self.map.is_free_at
        self._prior = lambda poses: np.where(free(poses[:, :2]), 0.0, -1e9)

    def _set_particles(self, poses: np.ndarray) -> None:
        self.poses = poses
        self.log_weights = np.full(poses.shape[0], -np.log(poses.shape[0]))
        self._last_odom = None
        self._log_w_slow = self._log_w_fast = None

    def _free_cells_at(self, index: np.ndarray) -> np.ndarray:
        """(K, 2) int64 (col, row): the free cells number ``index`` in row-major order."""
        linear = self._free_linear[index].astype(np.int64)
        return np.column_stack([linear % self.map.width, linear // self.map.width])

    def _uniform_free(self, n: int) -> np.ndarray:
        cells = self._free_cells_at(self.rng.integers(0, self._free_linear.size, n))
        xy = self.map.cell_to_world(cells) + (self.rng.random((n, 2)) - 0.5) * self.map.resolution
        yaw = self.rng.uniform(-np.pi, np.pi, n)
        return np.column_stack([xy, yaw])

    # -- inputs ---------------------------------------------------------------------------
    def add_odometry(self, stamps: np.ndarray | float, poses: np.ndarray) -> None:
        """Buffer odometry samples (odom frame): ``stamps`` (K,) [s], ``poses`` (K, 3)."""
        self.odometry.add(stamps, poses)

    def restart_odometry(self) -> None:
        """Forget the buffered odometry: its clock stepped, so later samples start a new time
        line. The last update's odometry pose is kept, so the caller must keep the poses
        continuous across the step (the localiser's OdometryFeeder does) for the particles not
        to move."""
        self.odometry = OdometryBuffer(self.odometry.horizon_s)
        # Buffered readings and lidar scans carry stamps of the old time line.
        self.counters["readings_dropped_clock"] += len(self.readings)
        self.readings.clear()
        self._counted(self.lidar, self.lidar.clear)

    def add_lidar(self, sweep: LidarSweep) -> None:
        """Queue a lidar scan for the range model (ignored when the filter does not use it)."""
        if self.lidar_range_model is None:
            self.counters["lidar_scans_ignored"] += 1
            return
        self._counted(self.lidar, lambda: self.lidar.add(sweep))

    def needs_update(self, stamp: float) -> bool:
        """Whether a scan whose latest reading is at ``stamp`` would pass the update gate."""
        if self.poses.shape[0] == 0 or not self.odometry.covers([stamp]):
            return False
        if self._last_odom is None:
            return True
        last, now = self._last_odom, self.odometry.at([stamp])[0]
        # relative(last, now)'s distance and turn without building it (the rotation into
        # last's frame keeps the distance): once per scan, where relative() was 20 us.
        moved = math.hypot(now[0] - last[0], now[1] - last[1])
        turned = abs(float(wrap_angle(now[2] - last[2])))
        return bool(moved >= self.params.update_min_d or turned >= self.params.update_min_a)

    def skip_gated_scan(self) -> None:
        """Count a scan that the caller did not pass in because ``needs_update`` said no (the
        offline runner then need not synthesise it when readings are not accumulated); the same
        counters ``process_scan`` keeps."""
        self.counters["scans"] += 1
        self.counters["scans_gated"] += 1

    def process_scan(self, scan: Scan) -> UpdateResult | None:
        """Run one update with ``scan``; None when the gate or the odometry says skip."""
        if self.poses.shape[0] == 0:
            raise RuntimeError("the filter has no particles: call initialise_* first")
        self.counters["scans"] += 1
        if not self.odometry.covers(scan.stamps):
            self.counters["scans_outside_odometry"] += 1
            return None
        if not self.needs_update(scan.stamp):
            self.counters["scans_gated"] += 1
            if self.params.accumulate_readings:
                start = time.perf_counter()
                matched = self.match_readings(scan)
                self._counted(self.readings, lambda: self.readings.add(matched))
                self.timing["preprocess_match_s"] += time.perf_counter() - start
            return None
        start = time.perf_counter()
        odom_ref = self.odometry.at([scan.stamp])[0]
        if self._last_odom is not None:
            self.poses = self.motion.sample(self.poses, self._last_odom, odom_ref, self.rng)
        self._last_odom = odom_ref
        t_motion = time.perf_counter()
        readings = self.match_readings(scan)
        if self.params.accumulate_readings:
            readings = self._with_buffered(readings)
        obs = self._observation(readings, odom_ref)
        ranges = self._lidar_observation(scan.stamp, odom_ref)
        t_observe = time.perf_counter()
        self.counters["readings_used"] += obs.count
        if self._prior is not None and self.params.anneal_first_update:
            result = self._anneal(obs, scan.stamp, ranges)
        else:
            log_lik = self._log_likelihood(self.poses, obs, ranges)
            result = self._weigh_and_resample(log_lik, scan.stamp)
        self._prior = None
        end = time.perf_counter()
        self.timing["motion_s"] += t_motion - start
        self.timing["preprocess_match_s"] += t_observe - t_motion
        self.timing["weigh_resample_s"] += end - t_observe
        self.counters["updates"] += 1
        return result

    # -- update steps ---------------------------------------------------------------------
    def _observe(self, scan: Scan, odom_ref: np.ndarray) -> Observation:
        """``scan`` alone (no buffered readings) as the sensor models see it at ``odom_ref``."""
        return self._observation(self.match_readings(scan), odom_ref)

    def match_readings(self, scan: Scan) -> Readings:
        """The scan's readings matched against the library (once per reading, pose-free)."""
        stamps = np.asarray(scan.stamps, dtype=np.float64)
        evidence = np.full(stamps.size, bool(scan.laser_on))
        if scan.valid is not None:
            evidence &= np.asarray(scan.valid, dtype=bool)
        self.counters["readings_no_laser"] += 0 if scan.laser_on else stamps.size
        self.counters["readings_invalid"] += int(scan.laser_on) * int(np.sum(~evidence))
        has = np.asarray(scan.has_spectrum, dtype=bool) & evidence
        likelihood = np.zeros((stamps.size, self.similarity.m))
        if self.params.uses_material and has.any():
            counts = np.asarray(scan.counts)
            every = bool(has.all())  # the usual scan: no row copies on the way
            processed = self.preprocessor.apply(counts if every else counts[has])
            # A row that is all zero carries no signal; one the preprocessor could not make
            # finite neither (denormal counts: the normalising sum underflows; the service
            # refuses those, tests/services/test_hostile.py; this keeps the weights finite).
            usable = signal_rows(processed)
            # The preprocessor output is finite and non-negative and the rows without
            # signal are gone, so the similarity need not check it again.
            if every and usable.all():
                likelihood = self.similarity.likelihood(processed, validate=False)
            else:
                rows = np.flatnonzero(has)[usable]
                if rows.size:
                    likelihood[rows] = self.similarity.likelihood(
                        processed[usable], validate=False
                    )
                has[np.flatnonzero(has)[~usable]] = False
            # None of the library: more likely a foreign spectrum than any library one.
            foreign = has & (likelihood.max(axis=1) < self.params.foreign_likelihood)
            evidence &= ~foreign
            self.counters["readings_foreign"] += int(foreign.sum())
        # Copies: arrays decoded from a message are read-only, and numba compiles a kernel
        # once more for a read-only argument; writable, every scan meets the same forms.
        bearings = np.array(scan.bearings, dtype=np.float64)
        ranges = np.array(scan.ranges, dtype=np.float64)
        return Readings(stamps, bearings, ranges, has, likelihood, evidence)

    def _with_buffered(self, readings: Readings) -> Readings:
        """``readings`` after those waiting in the buffer that odometry still covers."""
        newest, span = float(readings.stamps.max()), self.odometry.span
        kept = self._counted(self.readings, lambda: self.readings.take(newest, span))
        self.counters["updates_with_accumulated"] += bool(kept)
        return Readings.concatenate([*kept, readings])

    def _observation(self, readings: Readings, odom_ref: np.ndarray) -> Observation:
        """The readings placed at their stamps relative to ``odom_ref``, cast from the probe."""
        stamps = readings.stamps
        if np.all(stamps == stamps[0]):
            motion = np.zeros((stamps.size, 3))
        else:
            motion = relative(odom_ref, self.odometry.at(stamps))
        return Observation(
            offsets=sensor_offsets(motion, self.params.probe_frame),
            bearings=readings.bearings,
            ranges=readings.ranges,
            has_spectrum=readings.has_spectrum,
            material_likelihood=readings.likelihood,
            evidence=readings.evidence,
        )

    def _lidar_observation(self, stamp: float, odom_ref: np.ndarray) -> Observation | None:
        """The lidar's range observation for an update at ``stamp``, None to use the probe's
        ranges (or none: ``range_source`` lidar without a usable lidar scan)."""
        if self.lidar_range_model is None:
            return None
        obs = self._counted(self.lidar, lambda: self.lidar.take(stamp, odom_ref, self.odometry))
        if obs is None:
            self.counters["updates_without_lidar"] += 1
        return obs

    def _counted(self, source: LidarQueue | ReadingsBuffer, call: Callable[[], Any]) -> Any:
        """``call()``, adding what it counted in ``source.counters`` to the filter's counters."""
        before = dict(source.counters)
        out = call()
        for key, value in source.counters.items():
            self.counters[key] += value - before.get(key, 0)
        return out

    def _log_likelihood(
        self, poses: np.ndarray, obs: Observation, ranges: Observation | None = None
    ) -> np.ndarray:
        """Log-weight update (N,) of particles ``poses`` (N, 3) for the probe's ``obs`` and, if
        given, the lidar's range observation ``ranges`` (which then replaces the probe's ranges
        in the range model; the two sets of readings are weighed apart and multiplied)."""
        if self.progress is not None:
            self.progress()
        # Between evaluations, never inside one: no panorama row moves under a slot in use.
        # (The lidar's cache may be the probe's: a second trim right after one does nothing.)
        for cache in (self.cache, self.lidar_cache):
            dropped = cache.trim(poses[:, :2])
            if dropped:
                self.counters["panorama_cells_dropped"] += dropped
        p = self.params
        lidar = self.params.uses_lidar and (ranges is not None or p.range_source == "lidar")
        log_lik = self._probe_log_likelihood(poses, obs, with_range=not lidar)
        if ranges is not None:
            geometry = ScanGeometry(poses, ranges, self.lidar_cache)
            log_lik = log_lik + self._range_log_likelihood(
                self.lidar_range_model, geometry, p.lidar_reading_temperature
            )
        # A particle inside an obstacle or off the map cannot be the robot.
        free = self._free_at(poses)
        return np.where(free, log_lik, log_lik - 50.0)

    def _free_at(self, poses: np.ndarray) -> np.ndarray:
        """bool (N,): the particles on free cells (``MaterialMap.is_free_at``), compiled."""
        if not _kernels.available:
            return self.map.is_free_at(poses[:, :2])
        return _kernels.lookup(self.map, self.map.free, poses[:, :2], False)

    def _probe_log_likelihood(
        self, poses: np.ndarray, obs: Observation, with_range: bool
    ) -> np.ndarray:
        geometry = ScanGeometry(poses, obs, self.cache)
        p = self.params
        range_model = self.range_model if with_range else None
        if range_model is None and self.material_model is None:
            return np.zeros(poses.shape[0])
        if self.material_model is None:
            return self._range_log_likelihood(range_model, geometry, p.reading_temperature)
        if range_model is None and isinstance(self.material_model, MaterialBeamModel):
            # Materials only with the beam or label model: a categorical model, the fast path.
            model = self.material_model
            log_lik = combine_categorical(
                model.table(obs),
                lambda per_beam: model.summed(geometry, per_beam),
                p.eps_material,
                p.combination,
                p.reading_temperature,
                p.fusion,
            )
        else:
            p_range = range_model.probabilities(geometry) if range_model else None
            p_material = (
                self.material_model.probabilities(geometry) if self.material_model else None
            )
            log_lik = combine(
                p_range,
                p_material,
                p.eps_range if range_model else 0.0,
                p.eps_material,
                p.combination,
                p.reading_temperature,
                p.fusion,
            )
        return log_lik

    def _range_log_likelihood(
        self, model, geometry: ScanGeometry, temperature: float
    ) -> np.ndarray:
        """Log-weights (N,) of a range model alone: the likelihood field's compiled sum over
        readings where it has one, else ``combine`` of its (N, R) probabilities."""
        p = self.params
        if isinstance(model, RangeLikelihoodFieldModel):
            key = (p.eps_range, p.combination, p.fusion)
            sums = model.summed(geometry, lambda prob: reading_terms(prob, *key), key)
            if sums is not None:
                return finish(sums, p.combination, temperature)
        return combine(
            model.probabilities(geometry), None, p.eps_range, 0.0, p.combination, temperature,
            p.fusion,
        )  # fmt: skip

    def _anneal(self, obs: Observation, stamp: float, ranges: Observation | None) -> UpdateResult:
        p = self.params
        poses, _, stages = anneal(
            self.poses, lambda q: self._log_likelihood(q, obs, ranges), self._prior, self.rng,
            p.anneal_max_stages, p.anneal_ess_ratio, p.anneal_mh_steps, p.anneal_proposal_scale,
        )  # fmt: skip
        self.poses = poses
        self.log_weights = np.full(poses.shape[0], -np.log(poses.shape[0]))
        self.counters["anneal_stages"] += stages
        modes = analyse_modes(poses, np.ones(poses.shape[0]), self.convergence)
        n = poses.shape[0]
        return UpdateResult(stamp, modes.estimate, n, float(n), True, 0, False, modes)

    def _weigh_and_resample(self, log_lik: np.ndarray, stamp: float) -> UpdateResult:
        log_w = self.log_weights + log_lik
        recovered = False
        if not np.any(np.isfinite(log_w)):
            recovered = self._recover()
            log_w = self.log_weights.copy()
        log_w_avg, weights = normalise_log_weights(log_w)  # log sum_i w_prev_i * L_i
        self._track_averages(log_w_avg)
        log_w = log_w - log_w_avg
        modes = analyse_modes(self.poses, weights, self.convergence)
        ess = effective_sample_size(weights)
        resampled = False
        injected = 0
        if ess < self.params.resample_ess_ratio * weights.size:
            injected = self._resample(weights)
            resampled = True
        else:
            self.log_weights = log_w
        return UpdateResult(
            stamp, modes.estimate, self.poses.shape[0], ess, resampled, injected, recovered, modes
        )

    def _track_averages(self, log_w_avg: float) -> None:
        if self.params.alpha_slow <= 0:
            return
        if self._log_w_slow is None:
            self._log_w_slow = self._log_w_fast = log_w_avg
            return
        a_s, a_f = self.params.alpha_slow, self.params.alpha_fast
        self._log_w_slow = float(
            np.logaddexp(np.log1p(-a_s) + self._log_w_slow, np.log(a_s) + log_w_avg)
        )
        self._log_w_fast = float(
            np.logaddexp(np.log1p(-a_f) + self._log_w_fast, np.log(a_f) + log_w_avg)
        )

    def _resample(self, weights: np.ndarray) -> int:
        if self.params.kld is not None:
            index = kld_resample(self.poses, weights, self.params.kld, self.rng)
        else:
            index = low_variance_resample(weights, self.params.particles, self.rng)
        poses = self.poses[index]
        injected = 0
        if self._log_w_slow is not None:
            p_inject = max(0.0, 1.0 - float(np.exp(self._log_w_fast - self._log_w_slow)))
            injected = int(self.rng.binomial(poses.shape[0], p_inject)) if p_inject > 0 else 0
            if injected:
                poses[self.rng.choice(poses.shape[0], injected, replace=False)] = (
                    self._uniform_free(injected)
                )
                self.counters["particles_injected"] += injected
                # nav2 resets the averages after an injection so it does not repeat at once.
                self._log_w_fast = self._log_w_slow
        self.poses = poses
        self.log_weights = np.full(poses.shape[0], -np.log(poses.shape[0]))
        self.counters["resamples"] += 1
        return injected

    def _recover(self) -> bool:
        """All weights vanished: respread around the last estimate and say so."""
        centre = weighted_estimate(self.poses, np.ones(self.poses.shape[0])).pose
        log.warning("all particle weights vanished; reinitialising around %s", np.round(centre, 3))
        last_odom = self._last_odom
        self.initialise_gaussian(centre, np.asarray(self.params.recovery_sigma))
        self._last_odom = last_odom
        self.counters["recoveries"] += 1
        return True

    @property
    def last_update_odometry(self) -> np.ndarray | None:
        """Odometry pose (3,) (odom frame) at the last filter update, None before the first.

        With the estimate it fixes the map <- odom relation, so a restarted localiser can carry
        a saved pose forward by the odometry travelled since."""
        return None if self._last_odom is None else self._last_odom.copy()

    def estimate(self) -> PoseEstimate:
        """Current pose estimate: mean and covariance of the heaviest particle cluster."""
        return self.modes().estimate

    def modes(self) -> ModeAnalysis:
        """Clusters of the current particle set and whether it has converged."""
        weights = np.exp(self.log_weights - self.log_weights.max())
        return analyse_modes(self.poses, weights, self.convergence)

    def _range_model(self, max_range: float):
        p = self.params
        if p.range_model == "beam":
            return RangeBeamModel(self.map, p.range_beam, max_range)
        return RangeLikelihoodFieldModel(self.map, p.range_likelihood_field, max_range)

    def _material_model(self):
        p = self.params
        if p.material_model == "likelihood_field":
            return MaterialLikelihoodFieldModel(
                self.map, p.material_likelihood_field, p.max_range, p.foreign_likelihood
            )
        if p.material_model == "label":
            return MaterialLabelModel(self.map, p.material_label, p.max_range)
        return MaterialBeamModel(self.map, p.material_beam, p.max_range, p.foreign_likelihood)
