"""The localiser service: the filter engine behind Zenoh.

Threads. Zenoh callbacks (scans, odometry, truth, queries) only hand data over: scans to a
drop-oldest ring, odometry and truth to queues, commands to a command queue. The main loop
(``LocaliserService.run``) is the only user of the engine: it drains odometry, takes the next
scan, waits until odometry brackets the scan's last reading (or drops the scan after
``odometry_timeout_s``), updates the filter and publishes pose, particles and diagnostics. It
ticks a ``LoopWatchdog`` on every pass, in every wait and around each update: stuck for
``watchdog_stall_s``, the loop loses its health token and the supervisor restarts it as hung.

Input policy (clock faults, partitions, floods, bad payloads); every outcome is a counter in
the Diagnostics on ``loc/diagnostics`` (and in ``srv/loc/status``):

- A payload that does not decode (wrong encoding, version or type, truncated, oversized: the
  size limit is checked before decoding) never reaches the filter: ``payloads_rejected``
  (``payloads_rejected_scan`` / ``_odom`` / ``_truth`` per key); a malformed request on a
  ``srv/loc/*`` queryable gets an ErrorReply ``bad_request``: ``requests_rejected``.
- Scans are checked in this order before any waiting: no readings -> ``scans_rejected_empty``;
  content no instrument produces (``feeder.scan_problem``: more than ``feeder.MAX_READINGS``
  readings, a bearing beyond ``MAX_ABS_ANGLE_RAD``, a range beyond ``MAX_RANGE_M``, counts
  beyond ``MAX_ABS_COUNTS`` or subnormal, a spectral axis beyond ``MAX_ABS_WAVENUMBER``) ->
  ``scans_rejected_readings`` / ``_bearings`` / ``_ranges`` / ``_spectra`` / ``_axis``; ending
  at or before the last processed scan (out of order, duplicate) ->
  ``scans_rejected_order``; ending more than ``max_future_s`` after the newest odometry (plus
  ``max_time_rate`` times the local time since that odometry arrived) ->
  ``scans_rejected_future``; starting before the oldest odometry still buffered, or ending more
  than ``max_scan_age_s`` before the newest odometry (a backlog after a partition; not in
  lock-step, which processes every scan) -> ``scans_rejected_stale``. A scan within the
  tolerance waits up to ``odometry_timeout_s`` for odometry past its last reading, else
  ``scans_dropped_odometry``; off lock-step, with ``odometry_extrapolate_s``, a scan ending at
  most that long after the newest odometry does not wait: the odometry is extrapolated to its
  last reading (``odometry_extrapolated``; a sample arriving later that is not past the
  extrapolated one is dropped: ``odometry_superseded``). A full ring drops the oldest scan: ``scans_dropped_ring``.
  ``scans_dropped`` is the sum of all of these.
- Odometry (``feeder.OdometryFeeder``): a stamp not newer than the newest ->
  ``odometry_rejected_order``; a stamp further ahead than the local clock allows ->
  ``odometry_rejected_time_jump``; a finite pose beyond ``max_abs_position_m`` /
  ``max_abs_yaw_rad`` (1e6) -> ``odometry_rejected_implausible``; a step faster than
  ``max_odometry_speed_m_s`` / ``max_odometry_yaw_rate_rad_s`` -> ``odometry_jumps`` (the
  odometry reference is rebased: the particles do not move across the jump; a sample back on
  the line before the jump within 1 s undoes it: ``odometry_spikes``);
  ``odometry_rebase_after`` consecutive consistent samples rejected for their stamps -> ``odometry_rebases`` (a new time line: the odometry buffer
  restarts). ``odometry_rejected`` is the sum of the rejections.
- Lidar scans (``lidar/scan``, subscribed when the filter's range model takes them: eps_range > 0
  and range_source lidar or auto), handed to the engine from the main loop before each probe
  scan, with the scans' policy: no beams, more than ``feeder.MAX_BEAMS``, an angle or a range
  beyond the bounds above -> ``lidar_rejected_empty`` / ``_beams`` / ``_angles`` /
  ``_ranges``; ending at or before the last accepted one ->
  ``lidar_rejected_order``; later than the odometry's clock can show by now ->
  ``lidar_rejected_future``; before the oldest odometry buffered, or more than
  ``max_scan_age_s`` before the newest odometry -> ``lidar_rejected_stale``; a full ring drops
  the oldest: ``lidar_dropped_ring``; undecodable payloads: ``payloads_rejected_lidar``. The
  engine counts ``lidar_scans_used`` (one at most per update, see ``mcl.lidar``) and
  ``lidar_scans_unused``. The filter casts from its own ``lidar_mount``; a scan whose
  ``mount`` differs is counted in ``lidar_mount_mismatch`` (logged once).
- A ``srv/loc/set_pose`` request off the map, with a yaw beyond ``MAX_ABS_ANGLE_RAD`` or a
  sigma beyond the map's extent (``feeder.set_pose_problem``) gets an ErrorReply
  ``bad_request``: ``requests_refused_set_pose``.
- A non-finite estimate is never published: ``poses_non_finite`` counts the skipped ones.

Poses on ``loc/pose``. At each filter update: the estimate (the heaviest particle cluster's
mean and covariance) stamped with the scan's last reading. Between updates (``pose_rate_hz``
> 0): each accepted odometry sample newer than the last update yields a pose, the update's
map->odom correction ``T = estimate ⊕ odom(t_update)^-1`` applied to it (``T ⊕ odom(t)``),
stamped with the sample's stamp, with the update's covariance grown by the motion since
(``estimate.carry_estimate``: EKF prediction with the filter's alpha1..alpha4), the update's
particle count and converged flag, and update_stamp_ns the wall time it was made; at most
``pose_rate_hz`` on average in odometry time (``poses_between_updates`` counts them). All poses
share one header.seq sequence. An update's pose is stamped at its scan, so it can be older than
between-update poses sent before it (odometry runs ahead of the scans): order by stamp.
``converged`` (the flag, whether the pose is saved, ``srv/loc/status``) is the filter's mode
analysis: the heaviest cluster holds at least ``converged_min_weight`` of the weight and is
tight in position (``converged_std_m``) and heading (``converged_yaw_std_rad``).
- Arrival gaps (local clock): ``scan_gap_max_s`` / ``odometry_gap_max_s`` (largest pause
  between two arrivals), ``scan_gaps`` / ``odometry_gaps`` (pauses over ``input_gap_s``),
  ``last_scan_age_s`` / ``last_odometry_age_s`` (since the last arrival; -1.0: none yet),
  ``input_gap_max_s`` / ``input_gaps`` over both streams.
"""

from __future__ import annotations

import logging
import queue
import resource
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from raspectloc_common import keys
from raspectloc_common.bus import Bus, LoopWatchdog, QueryError, open_session
from raspectloc_common.errors import ConfigError
from raspectloc_common.geometry import compose, inverse, relative
from raspectloc_common.map_archive import load_map_archive
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.mcl.estimate import carry_estimate
from raspectloc_common.mcl.filter import MaterialMcl, Scan, UpdateResult
from raspectloc_common.messages import (
    ERR_BAD_REQUEST,
    ERR_UNAVAILABLE,
    Ack,
    Diagnostics,
    ErrorReply,
    GlobalLocaliseRequest,
    Header,
    LidarScan,
    MapReply,
    MapRequest,
    Message,
    Odometry,
    ParticleCloud,
    Pose2D,
    PoseEstimate,
    ProbeScan,
    SetPoseRequest,
    StatusReply,
    StatusRequest,
    Truth,
)
from raspectloc_common.spectra import Preprocessor
from services.localiser.feeder import (
    ArrivalGaps,
    LatencyWindow,
    OdometryFeeder,
    ScanRing,
    engine_lidar,
    engine_scan,
    lidar_problem,
    ns_to_s,
    scan_problem,
    set_pose_problem,
)
from services.localiser.params import InitialPoseParams, LocaliserConfig
from services.localiser.ros2_io import LocaliserRos2
from services.localiser.state import SavedPose, StateError, load_state, save_state

log = logging.getLogger(__name__)

_INIT_STREAM, _FILTER_STREAM = 3, 4  # as raspectloc_common.experiment
_POLL_S = 0.02
_COMMAND_WAIT_S = 5.0
# A stamp within this of the wall clock is taken for a wall-clock stamp (a real probe), so
# the probe-stamp-to-pose latency is meaningful; sim stamps start near 0.
_WALL_CLOCK_SLACK_S = 3600.0
_SCAN_REJECTIONS = ("scans_rejected_empty", "scans_rejected_order", "scans_rejected_future",
                    "scans_rejected_stale", "scans_rejected_readings",
                    "scans_rejected_bearings", "scans_rejected_ranges", "scans_rejected_spectra",
                    "scans_rejected_axis")  # fmt: skip
_LIDAR_REJECTIONS = ("lidar_rejected_order", "lidar_rejected_future", "lidar_rejected_stale",
                     "lidar_rejected_empty", "lidar_rejected_beams", "lidar_rejected_angles",
                     "lidar_rejected_ranges")  # fmt: skip
_LIDAR_RING = 64  # 6.4 s of a 10 Hz lidar: drained before every probe scan
# Engine counters reported as they are.
_ENGINE_COUNTERS = ("readings_used", "readings_accumulated", "readings_buffered",
                    "readings_dropped_buffer", "readings_dropped_age", "readings_dropped_odometry",
                    "lidar_scans_used", "lidar_scans_unused", "lidar_scans_outside_odometry",
                    "updates_without_lidar", "readings_no_laser", "readings_invalid",
                    "readings_foreign")  # fmt: skip


class _Command:
    """A request from a queryable, applied by the main loop; the handler waits for ``done``."""

    def __init__(self, apply: Callable[[], str]) -> None:
        self.apply = apply
        self.done = threading.Event()
        self.reply: Message = ErrorReply(code=ERR_UNAVAILABLE, message="not applied")


_MAP_QUERY_TIMEOUT_S = 5.0  # per srv/map/get attempt: a reply of tens of MB over a link
_MAP_RETRY_S = 0.5


def load_map(config: LocaliserConfig) -> tuple[MaterialMap, str]:
    """The map the filter believes and where it came from: the ``map`` folder, or with
    ``map_source: service`` whatever answers srv/map/get first (asked until ``map_timeout_s``;
    the reply's digest is checked as it decodes). ``ConfigError`` when none comes."""
    p = config.params
    if p.map_source == "folder":
        return MaterialMap.load(p.map), p.map
    deadline = time.monotonic() + p.map_timeout_s
    last = "nothing answered"
    with open_session(config.bus) as bus:
        while True:
            remaining = deadline - time.monotonic()
            try:
                reply = bus.query(keys.SRV_MAP_GET, MapRequest(), MapReply,
                                  timeout=max(0.1, min(_MAP_QUERY_TIMEOUT_S, remaining)))  # fmt: skip
                break
            except QueryError as err:
                last = str(err)
            if time.monotonic() + _MAP_RETRY_S >= deadline:
                raise ConfigError(
                    f"map_source: service: no map on {bus.key(keys.SRV_MAP_GET)} within "
                    f"map_timeout_s = {p.map_timeout_s:g} s ({last}); start the service that "
                    "serves it (e.g. `raspectloc replay RUN.mcap --serve-map`) or give map_source: "
                    "folder and map"
                )
            time.sleep(_MAP_RETRY_S)
    where = f"{bus.key(keys.SRV_MAP_GET)} ({reply.source})"
    return load_map_archive(reply.archive, where), f"{reply.source} via srv/map/get"


class LocaliserService:
    """Build the engine from ``config``; ``run(stop)`` serves until ``stop`` is set."""

    def __init__(self, config: LocaliserConfig, name: str = "localiser") -> None:
        self.config = config
        self.name = name
        p = config.params
        self.params = p
        self.map, self.map_origin = load_map(config)
        log.info("map: %s", self.map_origin)
        preprocessor = Preprocessor(p.preprocessing, self.map.axis)
        seed = np.random.SeedSequence(p.seed, spawn_key=(_FILTER_STREAM,))
        self.engine = MaterialMcl(self.map, config.filter, preprocessor, seed, p.convergence())
        # A tempered first update (a global start) on a crowded host can outlast
        # watchdog_stall_s; it advances between its likelihood evaluations, so tick there.
        self.engine.progress = self._tick
        self._scans = ScanRing(p.ring_capacity)
        self._lidar = ScanRing(_LIDAR_RING)
        self._last_lidar_ns = -1
        self._odometry: queue.SimpleQueue[tuple[Odometry, float]] = queue.SimpleQueue()
        self._truth: queue.SimpleQueue[Truth] = queue.SimpleQueue()
        self._commands: queue.SimpleQueue[_Command] = queue.SimpleQueue()
        self.feeder = OdometryFeeder(p.odometry_policy())
        self.counts: dict[str, int] = dict.fromkeys(
            ("scans_processed", "scans_dropped_odometry", *_SCAN_REJECTIONS, "pose_seq",
             "diag_seq", "particles_seq", "reinitialisations", "poses_non_finite",
             "poses_between_updates", *_LIDAR_REJECTIONS, "lidar_accepted",
             "lidar_mount_mismatch", "no_usable_spectra", "no_usable_spectra_alarms",
             "requests_refused_set_pose"), 0)  # fmt: skip
        self.scan_gaps = ArrivalGaps(p.input_gap_s)
        self.odometry_gaps = ArrivalGaps(p.input_gap_s)
        self._queryables: dict[str, Any] = {}
        self.latency = LatencyWindow(p.latency_window)
        self.stamp_latency = LatencyWindow(p.latency_window)
        self._subs: dict[str, Any] = {}
        self._status_lock = threading.Lock()
        self._status: dict[str, Any] = {"state": "starting", "pose": None, "cov": None}
        self._last: UpdateResult | None = None
        # The last update's (odometry at its stamp, map->odom correction, stamp_ns), for the
        # poses between updates; None before the first update and after a reinitialisation.
        self._anchor: tuple[np.ndarray, np.ndarray, int] | None = None
        self._next_pose_ns: int | None = None
        self._last_stamp_ns = -1
        self._spectra_since: float | None = None  # stamp of the last scan with a usable spectrum
        self._initialised = False
        self._pending_saved: tuple[SavedPose, np.ndarray] | None = None
        self._next_diag = self._next_particles = self._next_save = 0.0
        self._watchdog: LoopWatchdog | None = None
        self._ros2: LocaliserRos2 | None = None

    # -- lifecycle ------------------------------------------------------------------------
    def run(self, stop: threading.Event, ready: Callable[[], None] | None = None) -> None:
        """Open the bus, declare everything, announce health, serve until ``stop`` is set."""
        started = time.perf_counter()
        self.engine.warm_up()  # compile the numba kernels now, not on the first scan
        log.info("engine warmed up in %.1f s", time.perf_counter() - started)
        with open_session(self.config.bus) as bus:
            self._declare(bus)
            self._initialise_from_config()
            # The health token, withdrawn if the loop below stops ticking (a hung engine).
            self._watchdog = bus.loop_watchdog(self.name, self.params.watchdog_stall_s)
            log.info("%s ready on %s (%d particles, lockstep=%s)", self.name, bus.root,
                     self.engine.poses.shape[0], self.params.lockstep)  # fmt: skip
            if ready is not None:
                ready()
            try:
                while not stop.is_set():
                    self._step(bus, stop)
            finally:
                self._tick()
                self._save_state(force=True)
                self._publish_diagnostics(bus)
                log.info("%s stopping: %s", self.name, self._diagnostic_counters())

    def _declare(self, bus: Bus) -> None:
        self._subs["scan"] = bus.subscribe(keys.PROBE_SCAN, ProbeScan, self.on_scan)
        self._subs["odom"] = bus.subscribe(keys.ODOM, Odometry, self.on_odometry)
        if self.engine.lidar_range_model is not None:
            self._subs["lidar"] = bus.subscribe(keys.LIDAR_SCAN, LidarScan, self.on_lidar)
        if self._needs_truth(self.params.initial):
            self._subs["truth"] = bus.subscribe(keys.SIM_TRUTH, Truth, self._truth.put)
        q = self._queryables
        q["set_pose"] = bus.queryable(keys.SRV_LOC_SET_POSE, SetPoseRequest, self._on_set_pose)
        q["global"] = bus.queryable(keys.SRV_LOC_GLOBAL, GlobalLocaliseRequest, self._on_global)
        q["status"] = bus.queryable(keys.SRV_LOC_STATUS, StatusRequest, self._on_status)
        if self.params.ros2.enabled:
            self._ros2 = LocaliserRos2(bus, self.params.ros2, self._on_initial_pose)

    def on_scan(self, msg: ProbeScan) -> None:
        """Subscriber callback (Zenoh thread): note the arrival, hand the scan to the ring."""
        self.scan_gaps.note()
        self._scans.push(msg)
        if self._ros2 is not None:
            self._ros2.publish_scan(msg)

    def on_lidar(self, msg: LidarScan) -> None:
        """Subscriber callback (Zenoh thread): hand the lidar scan to its ring."""
        self._lidar.push(msg)

    def on_odometry(self, msg: Odometry) -> None:
        """Subscriber callback (Zenoh thread): note the arrival, queue the sample with it."""
        now = time.monotonic()
        self.odometry_gaps.note(now)
        self._odometry.put((msg, now))

    @staticmethod
    def _needs_truth(init: InitialPoseParams) -> bool:
        return init.mode == "truth_offset" or (
            init.fallback is not None and init.fallback.mode == "truth_offset"
        )

    # -- initial pose ---------------------------------------------------------------------
    def _initialise_from_config(self) -> None:
        init = self.params.initial
        if init.mode == "saved":
            path = self.params.state_file
            try:
                if path is None:
                    raise StateError("no state_file configured")
                saved = load_state(path)
            except StateError as err:
                fallback = init.fallback or InitialPoseParams(mode="global")
                log.warning("initial pose: cannot use the saved pose (%s); falling back to %s",
                            err, fallback.mode)  # fmt: skip
                init = fallback
            else:
                sigma = saved.sigma(np.asarray(init.sigma))
                if saved.odom is not None:
                    # Carry the pose forward by the odometry since it was saved (the robot kept
                    # moving while the localiser was down): wait for the first odometry sample.
                    self._pending_saved = (saved, sigma)
                    self._set_state("waiting_for_odometry")
                    return
                self.engine.initialise_gaussian(saved.pose, sigma)
                log.info("initial pose: saved %s (sigma %s) from %s",
                         np.round(saved.pose, 3), np.round(sigma, 3), path)  # fmt: skip
                self._set_initialised()
                return
        if init.mode == "gaussian":
            self.engine.initialise_gaussian(np.asarray(init.pose), np.asarray(init.sigma))
            self._set_initialised()
        elif init.mode == "global":
            self.engine.initialise_global()
            self._set_initialised()
        else:  # truth_offset: waits for the first Truth message in the main loop
            self._pending_truth_init = init
            self._set_state("waiting_for_truth")

    def _try_saved_init(self) -> None:
        odom_now = self.feeder.newest_pose
        if odom_now is None:
            return
        saved, sigma = self._pending_saved
        pose = compose(saved.pose, relative(saved.odom, np.asarray(odom_now)))
        # The carried pose is the robot's at ``odom_now``: the first update must move the
        # particles by the odometry after it (the first scan may come seconds later).
        self.engine.initialise_gaussian(pose, sigma, odometry=np.asarray(odom_now))
        log.info("initial pose: saved %s carried by odometry to %s (sigma %s) from %s",
                 np.round(saved.pose, 3), np.round(pose, 3), np.round(sigma, 3),
                 self.params.state_file)  # fmt: skip
        self._pending_saved = None
        self._set_initialised()

    def _try_truth_init(self) -> None:
        try:
            truth = self._truth.get_nowait()
        except queue.Empty:
            return
        init = self._pending_truth_init
        seed = self.params.seed if init.seed is None else init.seed
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_INIT_STREAM,)))
        first = np.array([truth.pose.x, truth.pose.y, truth.pose.yaw])
        start = first + rng.standard_normal(3) * np.asarray(init.sigma)
        self.engine.initialise_gaussian(start, np.asarray(init.sigma))
        log.info("initial pose: truth %s + offset -> %s", np.round(first, 3), np.round(start, 3))
        self._set_initialised()

    def _set_initialised(self) -> None:
        self._initialised = True
        self._set_state("running")

    def _set_state(self, state: str) -> None:
        with self._status_lock:
            self._status["state"] = state

    # -- main loop ------------------------------------------------------------------------
    def _tick(self) -> None:
        """Tell the watchdog the loop is alive: every step, every wait, around each update."""
        if self._watchdog is not None:
            self._watchdog.tick()

    def _step(self, bus: Bus, stop: threading.Event) -> None:
        self._tick()
        self._drain_commands()
        self._drain_odometry(bus=bus)
        if not self._initialised:
            if self._pending_saved is not None:
                self._try_saved_init()
            else:
                self._try_truth_init()
            item = None
            stop.wait(_POLL_S)
        else:
            item = self._scans.get(timeout=_POLL_S)
        if item is not None:
            self._handle_scan(bus, stop, *item)
        self._periodic(bus)

    def _drain_odometry(self, timeout: float | None = None, bus: Bus | None = None) -> None:
        """Hand queued odometry to the feeder; with ``bus``, publish the poses between updates."""
        try:
            msg = self._odometry.get(timeout=timeout) if timeout else self._odometry.get_nowait()
        except queue.Empty:
            return
        while True:
            odom, arrival = msg
            p = odom.pose
            if not self.feeder.push(ns_to_s(odom.header.stamp_ns), (p.x, p.y, p.yaw), arrival):
                log.debug("odometry at %d ns rejected", odom.header.stamp_ns)
            elif bus is not None:
                self._publish_between_updates(bus, odom.header.stamp_ns)
                self._broadcast_transform(odom)
            if self.feeder.rebased:
                self._rebase_odometry()
            try:
                msg = self._odometry.get_nowait()
            except queue.Empty:
                return

    def _rebase_odometry(self) -> None:
        """The odometry clock stepped (see OdometryFeeder): restart the buffer on the new time
        line; the feeder kept the pose continuous, so the particles do not move."""
        self.feeder.rebased = False
        self.engine.restart_odometry()
        self._last_stamp_ns = -1
        self._last_lidar_ns = -1
        # The correction stays valid (the poses are continuous); the stamps start afresh.
        if self._anchor is not None:
            self._anchor = (self._anchor[0], self._anchor[1], -1)
        self._next_pose_ns = None
        log.warning("odometry clock stepped: new time line from %.3f s", self.feeder.newest_stamp)

    def _drain_commands(self) -> None:
        while True:
            try:
                command = self._commands.get_nowait()
            except queue.Empty:
                return
            try:
                command.reply = Ack(message=command.apply())
            except Exception as err:  # reply, do not kill the loop
                log.exception("command failed")
                command.reply = ErrorReply(code="internal", message=str(err)[:4000])
            command.done.set()

    def _handle_scan(self, bus: Bus, stop: threading.Event, msg: ProbeScan, received: float):
        stamp_ns = int(msg.stamps_ns.max()) if msg.n_readings else msg.header.stamp_ns
        rejection = self._scan_rejection(msg, stamp_ns)
        if rejection is not None:
            self.counts[rejection] += 1
            log.debug("scan at %d ns: %s", stamp_ns, rejection)
            return
        t_end = ns_to_s(stamp_ns)
        deadline = time.monotonic() + self.params.odometry_timeout_s
        exact = self.params.lockstep
        ahead = 0.0 if exact else self.params.odometry_extrapolate_s
        while not self.feeder.ready_for(t_end, exact, ahead) and not stop.is_set():
            if time.monotonic() >= deadline:
                break
            self._tick()
            self._drain_commands()
            self._drain_odometry(timeout=_POLL_S, bus=bus)
        self.feeder.feed(self.engine, t_end, ahead)
        self._drain_lidar()
        scan = engine_scan(msg, self.map.axis)
        if not self.engine.odometry.covers(scan.stamps):
            self.counts["scans_dropped_odometry"] += 1
            log.debug("scan at %d ns dropped: no odometry for it in time", stamp_ns)
            self._publish_diagnostics(bus)
            return
        self._last_stamp_ns = stamp_ns
        self._track_spectra(scan, t_end)
        self._tick()
        result = self.engine.process_scan(scan)
        self._tick()
        self.counts["scans_processed"] += 1
        if result is not None:
            self._publish_update(bus, result, stamp_ns, received)
        self._publish_diagnostics(bus)

    def _track_spectra(self, scan: Scan, t_end: float) -> None:
        """Follow how long the scans have carried no usable spectrum (scan stamp time)."""
        usable = bool(scan.laser_on) and bool(np.any(scan.has_spectrum))
        if usable or self._spectra_since is None:
            if usable and self.counts["no_usable_spectra"]:
                log.warning("usable spectra again after %.1f s without", t_end - self._spectra_since)
            self._spectra_since = t_end
            self.counts["no_usable_spectra"] = 0
            return
        gap = t_end - self._spectra_since
        if gap >= self.params.no_spectra_warn_s and not self.counts["no_usable_spectra"]:
            self.counts["no_usable_spectra"] = 1
            self.counts["no_usable_spectra_alarms"] += 1
            log.warning("no usable spectra for %.1f s (laser %s): the pose rests on odometry%s",
                        gap, "on" if scan.laser_on else "OFF",
                        " and ranges" if self.engine.params.uses_range else "")  # fmt: skip

    def _spectra_gap_s(self) -> float:
        if self._spectra_since is None or not self.counts["no_usable_spectra"]:
            return 0.0
        return max(0.0, ns_to_s(self._last_stamp_ns) - self._spectra_since)

    def _drain_lidar(self) -> None:
        """Hand the queued lidar scans that pass the input policy to the engine."""
        while (item := self._lidar.get(timeout=0.0)) is not None:
            msg = item[0]
            rejection = self._lidar_rejection(msg)
            if rejection is not None:
                self.counts[rejection] += 1
                log.debug("lidar scan at %d ns: %s", msg.header.stamp_ns, rejection)
                continue
            mount = (msg.mount.x, msg.mount.y, msg.mount.yaw)
            if not np.allclose(mount, self.config.filter.lidar_mount, atol=1e-6):
                if self.counts["lidar_mount_mismatch"] == 0:
                    log.warning("lidar scans say mount %s; the filter casts from lidar_mount %s",
                                mount, self.config.filter.lidar_mount)  # fmt: skip
                self.counts["lidar_mount_mismatch"] += 1
            self._last_lidar_ns = msg.header.stamp_ns
            self.counts["lidar_accepted"] += 1
            self.engine.add_lidar(engine_lidar(msg))

    def _lidar_rejection(self, msg: LidarScan) -> str | None:
        stamp_ns = msg.header.stamp_ns
        if (problem := lidar_problem(msg)) is not None:
            return f"lidar_rejected_{problem}"
        if stamp_ns <= self._last_lidar_ns:
            return "lidar_rejected_order"
        head, t = self.feeder.newest_stamp, ns_to_s(stamp_ns)
        if head is None:
            return None
        if t > self.feeder.latest_plausible(time.monotonic()):
            return "lidar_rejected_future"
        span = self.engine.odometry.span
        oldest = span[0] if span is not None else self.feeder.oldest_pending
        p = self.params
        too_old = not p.lockstep and p.max_scan_age_s > 0 and head - t > p.max_scan_age_s
        if too_old or (oldest is not None and t < oldest):
            return "lidar_rejected_stale"
        return None

    def _scan_rejection(self, msg: ProbeScan, stamp_ns: int) -> str | None:
        """The counter of the policy that rejects ``msg`` (module docstring), None to go on."""
        if msg.n_readings == 0:
            return "scans_rejected_empty"
        if (problem := scan_problem(msg)) is not None:
            return f"scans_rejected_{problem}"
        if stamp_ns <= self._last_stamp_ns:
            return "scans_rejected_order"
        head = self.feeder.newest_stamp
        if head is None:
            return None  # no odometry yet: wait for it (odometry_timeout_s)
        p, t_end = self.params, ns_to_s(stamp_ns)
        # Ahead of what the odometry's clock can show by now (so a stale head after an
        # odometry outage does not turn the first scans back into "future" ones).
        if t_end > self.feeder.latest_plausible(time.monotonic()):
            return "scans_rejected_future"
        span = self.engine.odometry.span
        oldest = span[0] if span is not None else self.feeder.oldest_pending
        # Lock-step processes every scan however far the odometry runs ahead (it is fed only
        # up to each scan, so the buffer check below still holds).
        too_old = not p.lockstep and p.max_scan_age_s > 0 and head - t_end > p.max_scan_age_s
        if too_old or (oldest is not None and ns_to_s(int(msg.stamps_ns.min())) < oldest):
            return "scans_rejected_stale"
        return None

    def _publish_update(self, bus: Bus, result: UpdateResult, stamp_ns: int, received: float):
        est = result.estimate
        if not (np.all(np.isfinite(est.pose)) and np.all(np.isfinite(est.covariance))):
            self.counts["poses_non_finite"] += 1
            log.error("non-finite estimate at %d ns not published", stamp_ns)
            return
        cov = 0.5 * (est.covariance + est.covariance.T)
        converged = result.modes.converged
        self.counts["pose_seq"] += 1
        msg = PoseEstimate(
            header=Header(seq=self.counts["pose_seq"], stamp_ns=stamp_ns, frame="map"),
            pose=Pose2D(*(float(v) for v in est.pose)), covariance=cov,
            particle_count=int(result.particles), converged=bool(converged),
            update_stamp_ns=time.time_ns(),
        )  # fmt: skip
        bus.publish(keys.LOC_POSE, msg, block=self.params.lockstep)
        self.latency.add(time.perf_counter() - received)
        wall_gap = msg.update_stamp_ns * 1e-9 - stamp_ns * 1e-9
        if 0.0 <= wall_gap < _WALL_CLOCK_SLACK_S:
            self.stamp_latency.add(wall_gap)
        self._last = result
        odom = self.engine.last_update_odometry
        self._anchor = None if odom is None else (odom, compose(est.pose, inverse(odom)), stamp_ns)
        if self._ros2 is not None:
            self._ros2.publish_pose(msg)  # its /tf goes out with the next odometry sample
        with self._status_lock:
            self._status.update(pose=msg.pose, cov=cov, converged=converged)
        self._maybe_publish_particles(bus, stamp_ns)
        self._save_state(force=False)

    def _publish_between_updates(self, bus: Bus, stamp_ns: int) -> None:
        """The pose at the odometry sample just accepted (stamp ``stamp_ns``): the last
        update's map->odom correction applied to it (module docstring), rate-limited."""
        rate, anchor, odom_now = self.params.pose_rate_hz, self._anchor, self.feeder.newest_pose
        if rate <= 0 or anchor is None or odom_now is None or stamp_ns <= anchor[2]:
            return
        if self._next_pose_ns is not None and stamp_ns < self._next_pose_ns:
            return
        # Average rate <= pose_rate_hz while a sample up to half a period early still passes
        # (odometry stamps jitter): the due time advances by one period from the later of the
        # last due time and half a period before this stamp.
        period_ns = round(1e9 / rate)
        due = stamp_ns - period_ns // 2
        previous = due if self._next_pose_ns is None else self._next_pose_ns
        self._next_pose_ns = max(due, previous) + period_ns
        odom_update, correction, _ = anchor
        last = self._last
        odom = np.asarray(odom_now, dtype=np.float64)
        pose = compose(correction, odom)
        m = self.engine.params.motion
        carried = carry_estimate(
            last.estimate, relative(odom_update, odom), (m.alpha1, m.alpha2, m.alpha3, m.alpha4)
        )
        cov = 0.5 * (carried.covariance + carried.covariance.T)
        if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(cov))):
            self.counts["poses_non_finite"] += 1
            return
        self.counts["pose_seq"] += 1
        self.counts["poses_between_updates"] += 1
        msg = PoseEstimate(
            header=Header(seq=self.counts["pose_seq"], stamp_ns=stamp_ns, frame="map"),
            pose=Pose2D(*(float(v) for v in pose)), covariance=cov,
            particle_count=int(last.particles), converged=bool(last.modes.converged),
            update_stamp_ns=time.time_ns(), from_update=False,
        )  # fmt: skip
        bus.publish(keys.LOC_POSE, msg, block=self.params.lockstep)
        with self._status_lock:
            self._status.update(pose=msg.pose, cov=cov)

    def _broadcast_transform(self, odom: Odometry) -> None:
        """ROS 2 /tf map->odom at an accepted odometry sample (``ros2_io``): the last update's
        correction applied to the feeder's pose, against the source's own pose."""
        anchor, corrected = self._anchor, self.feeder.newest_pose
        if self._ros2 is None or anchor is None or corrected is None:
            return
        map_pose = compose(anchor[1], np.asarray(corrected, dtype=np.float64))
        raw = (odom.pose.x, odom.pose.y, odom.pose.yaw)
        if np.all(np.isfinite(map_pose)):
            self._ros2.publish_transform(odom.header.stamp_ns, map_pose, raw)

    def _maybe_publish_particles(self, bus: Bus, stamp_ns: int) -> None:
        rate = self.params.particles_rate_hz
        now = time.monotonic()
        if rate <= 0 or now < self._next_particles:
            return
        self._next_particles = now + 1.0 / rate
        log_w = self.engine.log_weights
        weights = np.exp(log_w - log_w.max())
        self.counts["particles_seq"] += 1
        cloud = ParticleCloud(
            header=Header(seq=self.counts["particles_seq"], stamp_ns=stamp_ns, frame="map"),
            poses=self.engine.poses.astype(np.float32),
            weights=(weights / weights.sum()).astype(np.float32),
        )
        bus.publish(keys.LOC_PARTICLES, cloud)
        if self._ros2 is not None:
            self._ros2.publish_particles(cloud)

    def _periodic(self, bus: Bus) -> None:
        if time.monotonic() >= self._next_diag:
            self._publish_diagnostics(bus)

    def _publish_diagnostics(self, bus: Bus) -> None:
        self._next_diag = time.monotonic() + self.params.diagnostics_period_s
        counters = self._diagnostic_counters()
        with self._status_lock:
            self._status["counters"] = counters
        self.counts["diag_seq"] += 1
        msg = Diagnostics(
            header=Header(seq=self.counts["diag_seq"], stamp_ns=time.time_ns()),
            service=self.name,
            counters=counters,
        )
        try:
            bus.publish(keys.LOC_DIAGNOSTICS, msg, block=self.params.lockstep)
        except Exception as err:  # at shutdown the session may be going away
            log.debug("diagnostics not published: %s", err)

    def _diagnostic_counters(self) -> dict[str, int | float]:
        subs = {k: s.counters() for k, s in self._subs.items()}
        c = self.counts
        rejected_scans = sum(c[k] for k in _SCAN_REJECTIONS)
        dropped = self._scans.dropped + c["scans_dropped_odometry"] + rejected_scans
        engine = self.engine.counters
        out: dict[str, int | float] = {
            "scans_received": subs.get("scan", {}).get("received", 0),
            "scans_dropped": dropped,
            "scans_dropped_ring": self._scans.dropped,
            "scans_dropped_odometry": c["scans_dropped_odometry"],
            **{k: c[k] for k in _SCAN_REJECTIONS},
            "scans_processed": c["scans_processed"],
            "scans_gated": int(engine["scans_gated"]),
            "scans_outside_odometry": int(engine["scans_outside_odometry"]),
            "updates": int(engine["updates"]),
            "resamples": int(engine["resamples"]),
            "recoveries": int(engine["recoveries"]),
            "reinitialisations": c["reinitialisations"],
            **self._rejection_counters(subs),
            "odometry_received": self.feeder.received,
            "odometry_rejected": self.feeder.rejected,
            **{f"odometry_{k}": v for k, v in self.feeder.counts.items() if k != "received"},
            "lidar_received": subs.get("lidar", {}).get("received", 0),
            "lidar_accepted": c["lidar_accepted"],
            "lidar_dropped_ring": self._lidar.dropped,
            **{k: c[k] for k in _LIDAR_REJECTIONS},
            "lidar_mount_mismatch": c["lidar_mount_mismatch"],
            **{k: int(engine[k]) for k in _ENGINE_COUNTERS},
            "requests_refused_set_pose": c["requests_refused_set_pose"],
            "poses_non_finite": c["poses_non_finite"],
            "poses_between_updates": c["poses_between_updates"],
            "no_usable_spectra": c["no_usable_spectra"],
            "no_usable_spectra_s": self._spectra_gap_s(),
            "no_usable_spectra_alarms": c["no_usable_spectra_alarms"],
            **self._gap_counters(),
            "particles": int(self.engine.poses.shape[0]),
            "memory_peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "panorama_cells": int(self.engine.cache.cells_filled),
            **self.latency.summary("latency_receipt_to_pose"),
            **self.stamp_latency.summary("latency_stamp_to_pose"),
            **(self._ros2.counters() if self._ros2 is not None else {}),
        }
        if self._last is not None:
            out["position_std_m"] = float(self._last.estimate.position_std)
            out["ess"] = float(self._last.ess)
            modes = self._last.modes
            out["converged"] = int(modes.converged)
            out["modes"] = modes.modes
            out["mode_weight"] = modes.mode_weight
            out["yaw_circular_std_rad"] = min(modes.yaw_circular_std, 1e3)  # finite for msgpack
        return out

    def _rejection_counters(self, subs: dict[str, dict[str, int]]) -> dict[str, int]:
        queries = {k: q.counters() for k, q in self._queryables.items()}
        return {
            "payloads_rejected": sum(s["rejected"] for s in subs.values()),
            **{f"payloads_rejected_{k}": s["rejected"] for k, s in subs.items()},
            "requests_rejected": sum(q["rejected"] for q in queries.values()),
            **{f"requests_rejected_{k}": q["rejected"] for k, q in queries.items()},
        }

    def _gap_counters(self) -> dict[str, int | float]:
        now = time.monotonic()
        scan, odom = (
            self.scan_gaps.summary("scan", now),
            self.odometry_gaps.summary("odometry", now),
        )
        return {
            **scan,
            **odom,
            "input_gap_max_s": max(scan["scan_gap_max_s"], odom["odometry_gap_max_s"]),
            "input_gaps": scan["scan_gaps"] + odom["odometry_gaps"],
        }

    def _save_state(self, force: bool) -> None:
        path = self.params.state_file
        if path is None or self._last is None:
            return
        now = time.monotonic()
        if not force and now < self._next_save:
            return
        est = self._last.estimate
        if not self._last.modes.converged:
            return  # an unconverged pose would make a restart resume from the wrong place
        self._next_save = now + self.params.state_period_s
        try:
            odom = self.engine.last_update_odometry
            # Saved in the odometry source's own frame: a restarted localiser starts without
            # the feeder's jump correction, so that is the frame it carries the pose in.
            if odom is not None:
                odom = self.feeder.source_frame(odom)
            save_state(path, SavedPose(est.pose, est.covariance, self._last_stamp_ns, odom))
        except OSError as err:
            log.warning("cannot save the pose to %s: %s", path, err)

    # -- queryables (Zenoh threads: hand work to the main loop) ---------------------------
    def _submit(self, apply: Callable[[], str]) -> Message:
        command = _Command(apply)
        self._commands.put(command)
        if not command.done.wait(_COMMAND_WAIT_S):
            return ErrorReply(code=ERR_UNAVAILABLE, message="the localiser is busy; try again")
        return command.reply

    def _on_set_pose(self, request: SetPoseRequest) -> Message:
        pose = np.array([request.pose.x, request.pose.y, request.pose.yaw])
        problem = self._initial_pose_problem(pose, np.sqrt(np.diag(request.covariance)))
        if problem is not None:
            with self._status_lock:  # Zenoh threads
                self.counts["requests_refused_set_pose"] += 1
            return ErrorReply(code=ERR_BAD_REQUEST, message=problem)
        return self._submit(self._reinitialise_at(pose, np.sqrt(np.diag(request.covariance))))

    def _initial_pose_problem(self, pose: np.ndarray, sigma: np.ndarray) -> str | None:
        """Why a requested initial pose is refused (off the map, or ``set_pose_problem``)."""
        with np.errstate(all="ignore"):  # 1e308 / resolution overflows: off the map anyway
            cell = self.map.world_to_cell(np.clip(pose[None, :2], -1e12, 1e12))
        if not self.map.in_bounds(cell)[0]:
            return f"pose {pose[:2]} lies outside the map"
        extent = float(np.hypot(self.map.width, self.map.height) * self.map.resolution)
        return set_pose_problem(pose, sigma, extent)

    def _on_initial_pose(self, pose: np.ndarray, sigma: np.ndarray) -> None:
        """ROS 2 /initialpose (a Zenoh thread): as srv/loc/set_pose, without a reply to wait
        for (a pose outside the map, or refused by ``set_pose_problem``, is logged and
        ignored)."""
        problem = self._initial_pose_problem(pose, sigma)
        if problem is not None:
            log.warning("initial pose %s ignored: %s", np.round(pose, 3), problem)
            return
        self._commands.put(_Command(self._reinitialise_at(pose, sigma)))

    def _reinitialise_at(self, pose: np.ndarray, sigma: np.ndarray) -> Callable[[], str]:
        def apply() -> str:
            # The pose is where the robot is now: later odometry moves it at the next update.
            odom_now = self.feeder.newest_pose
            self.engine.initialise_gaussian(
                pose, sigma, odometry=None if odom_now is None else np.asarray(odom_now)
            )
            self._after_reinit()
            return f"reinitialised around {np.round(pose, 3).tolist()}"

        return apply

    def _on_global(self, request: GlobalLocaliseRequest) -> Message:
        def apply() -> str:
            self.engine.initialise_global()
            self._after_reinit()
            return f"global localisation with {self.engine.poses.shape[0]} particles"

        return self._submit(apply)

    def _after_reinit(self) -> None:
        self.counts["reinitialisations"] += 1
        self._last = None
        self._anchor = self._next_pose_ns = None
        self._set_initialised()
        with self._status_lock:
            self._status.update(pose=None, cov=None, converged=False)

    def _on_status(self, request: StatusRequest) -> StatusReply:
        with self._status_lock:
            status = dict(self._status)
        counters = dict(status.get("counters") or {})
        if status["cov"] is not None:
            cov = status["cov"]
            for (i, a), (j, b) in ((x, y) for x in enumerate("xyw") for y in enumerate("xyw")):
                if j >= i:
                    counters[f"cov_{a}{b}"] = float(cov[i, j])
        return StatusReply(
            service=self.name, state=status["state"], converged=bool(status.get("converged")),
            pose=status["pose"], counters=counters,
        )  # fmt: skip
