"""The viewer service: the localiser's bus traffic, logged to rerun.

Layout (entity paths). ``map``: 2-D view in map pixels with y up (the grid is logged flipped,
so 1 unit = one cell, u = (x - ox) / res, v = H - (y - oy) / res):
``map/materials`` segmentation image (class 0 free, 1..L the legend's materials with their
colours and names, L+1 occupied without a legend entry, L+2 unknown), ``map/particles``
(points), ``map/estimate/pose`` and ``map/truth/pose`` (arrows), ``map/estimate/path`` and
``map/truth/path`` (line strips). ``spectrum``: the latest observed spectrum
(``spectrum/observed``) against the library spectrum of the material that a ray from the
estimate along that reading's bearing hits (``spectrum/map``), both preprocessed and scaled
to a peak of 1, wavenumber on x. ``diagnostics/<counter>``: a few localiser figures (scalars).
Everything is on the ``sim_time`` timeline (the messages' stamps, seconds).

Zenoh callbacks only queue messages; one loop thread does all the rerun logging.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from raspectloc_common import keys
from raspectloc_common.bus import Bus, BusConfig, open_session
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.messages import Diagnostics, ParticleCloud, PoseEstimate, ProbeScan, Truth
from raspectloc_common.spectra import PreprocessingParams, Preprocessor

log = logging.getLogger(__name__)

_POLL_S = 0.05
_ARROW_M = 0.6
_SPECTRUM_HEIGHT = 0.35  # of the axis span: the spectrum panel's aspect
_DIAGNOSTICS = ("latency_receipt_to_pose_p50_s", "latency_receipt_to_pose_p99_s",
                "position_std_m", "scans_dropped", "particles")  # fmt: skip


@dataclass(frozen=True)
class ViewerParams:
    """Settings of the viewer service (the ``viewer:`` section)."""

    map: str = ""
    """Material map folder (relative: from the working directory)."""
    rrd: str | None = None
    """Write the recording to this .rrd file (the --rrd flag overrides)."""
    serve: bool = False
    """Serve the recording live: a gRPC server and the rerun web viewer (--serve)."""
    bind_ip: str = "127.0.0.1"
    """Address the gRPC server binds (0.0.0.0 to reach it from another host)."""
    grpc_port: int = 9876
    """Port of the gRPC server a rerun viewer connects to."""
    web_port: int = 9090
    """Port of the web viewer (http://localhost:<port>)."""
    open_browser: bool = False
    """Open the web viewer in a browser when serving."""
    application_id: str = "raspectloc"
    """Rerun application id."""
    max_particles: int = 2000
    """At most this many particles are drawn (evenly subsampled)."""
    max_path_points: int = 20000
    """Paths keep their latest this many points."""
    truth_rate_hz: float = 10.0
    """Highest rate at which the true pose is drawn [Hz] (the path keeps every 5 cm)."""
    max_range: float = 12.0
    """Range of the ray cast from the estimate for the map's spectrum [m]."""

    def __post_init__(self) -> None:
        if not self.map:
            raise ValueError("map: the material map folder is required")
        for name in ("grpc_port", "web_port"):
            if not 0 <= getattr(self, name) <= 65535:
                raise ValueError(f"{name}: must be a port 0..65535, got {getattr(self, name)}")
        if self.max_particles < 1 or self.max_path_points < 2:
            raise ValueError("max_particles: must be >= 1; max_path_points: must be >= 2")
        for name in ("truth_rate_hz", "max_range"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name}: must be finite and > 0, got {getattr(self, name)}")


def _sinks(params: ViewerParams) -> tuple[list[Any], str | None]:
    sinks: list[Any] = []
    uri = None
    if params.rrd:
        sinks.append(rr.FileSink(params.rrd))
    if params.serve:
        server = rr.GrpcServerSink(params.bind_ip, params.grpc_port)
        sinks.append(server)
        uri = server.uri
    if not sinks:
        raise ValueError("nothing to do: give --rrd PATH and/or --serve")
    return sinks, uri


def blueprint() -> rrb.Blueprint:
    """Map on the left; spectrum and diagnostics on the right."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="/map", name="map"),
            rrb.Vertical(
                rrb.Spatial2DView(origin="/spectrum", name="spectrum"),
                rrb.TimeSeriesView(origin="/diagnostics", name="diagnostics"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class Viewer:
    """Logs map, particles, poses, paths and spectra to one rerun recording."""

    def __init__(self, grid_map: MaterialMap, params: ViewerParams) -> None:
        self.map = grid_map
        self.params = params
        self.rec = rr.RecordingStream(params.application_id)
        self.preprocessor = Preprocessor(PreprocessingParams(), grid_map.axis)
        self._library = self.preprocessor.apply(grid_map.spectra)
        self._paths: dict[str, list[tuple[float, float]]] = {"estimate": [], "truth": []}
        self._estimate: np.ndarray | None = None
        self._next_truth = -math.inf
        self.logged: dict[str, int] = dict.fromkeys(
            ("map", "pose", "particles", "truth", "spectrum", "diagnostics"), 0
        )

    def start(self) -> str | None:
        """Attach the sinks, log the static map; the gRPC URI when serving."""
        sinks, uri = _sinks(self.params)
        self.rec.set_sinks(*sinks, default_blueprint=blueprint())
        if uri is not None:
            rr.serve_web_viewer(
                web_port=self.params.web_port, open_browser=self.params.open_browser,
                connect_to=uri,
            )  # fmt: skip
            log.info("rerun: web viewer on http://localhost:%d, gRPC %s",
                     self.params.web_port, uri)  # fmt: skip
        self._log_map()
        return uri

    def close(self) -> None:
        """Flush and detach (writes the .rrd footer)."""
        self.rec.flush()
        self.rec.disconnect()

    # -- conversions ----------------------------------------------------------------------
    def to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """Map-frame xy (N, 2) [m] -> (N, 2) view coordinates (cells, y up)."""
        ox, oy, _ = self.map.origin
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        u = (xy[:, 0] - ox) / self.map.resolution
        v = self.map.height - (xy[:, 1] - oy) / self.map.resolution
        return np.column_stack([u, v])

    def _arrow(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        length = _ARROW_M / self.map.resolution
        vector = np.array([[math.cos(pose[2]), -math.sin(pose[2])]]) * length  # v points down
        return self.to_pixels(pose[:2]), vector

    def _time(self, stamp_ns: int) -> None:
        self.rec.set_time("sim_time", duration=stamp_ns / 1e9)

    # -- logging --------------------------------------------------------------------------
    def _log_map(self) -> None:
        m = self.map
        n = len(m.materials)
        classes = np.where(m.legend_id >= 0, m.legend_id + 1, 0)
        classes = np.where((m.legend_id < 0) & m.occupied, n + 1, classes)
        classes = np.where(m.unknown, n + 2, classes).astype(np.uint8 if n < 250 else np.uint16)
        infos = [rr.AnnotationInfo(0, "free", (255, 255, 255))]
        infos += [
            rr.AnnotationInfo(i + 1, mat.name, mat.colour) for i, mat in enumerate(m.materials)
        ]
        infos += [rr.AnnotationInfo(n + 1, "occupied (no material)", (110, 110, 110)),
                  rr.AnnotationInfo(n + 2, "unknown", (200, 200, 200))]  # fmt: skip
        self.rec.log("map", rr.AnnotationContext(infos), static=True)
        self.rec.log("map/materials", rr.SegmentationImage(classes[::-1]), static=True)
        self.logged["map"] += 1

    def pose(self, msg: PoseEstimate) -> None:
        self._time(msg.header.stamp_ns)
        pose = np.array([msg.pose.x, msg.pose.y, msg.pose.yaw])
        self._estimate = pose
        origin, vector = self._arrow(pose)
        colour = (20, 160, 60) if msg.converged else (230, 120, 20)
        self.rec.log("map/estimate/pose", rr.Arrows2D(origins=origin, vectors=vector,
                                                      colors=colour, radii=1.5))  # fmt: skip
        self._extend("estimate", pose, colour=(20, 160, 60))
        self.logged["pose"] += 1

    def truth(self, msg: Truth, now: float) -> None:
        pose = np.array([msg.pose.x, msg.pose.y, msg.pose.yaw])
        path = self._paths["truth"]
        moved = not path or np.hypot(*(self.to_pixels(pose[:2])[0] - path[-1])) * (
            self.map.resolution) >= 0.05  # fmt: skip
        if now < self._next_truth and not moved:
            return
        self._next_truth = now + 1.0 / self.params.truth_rate_hz
        self._time(msg.header.stamp_ns)
        origin, vector = self._arrow(pose)
        self.rec.log("map/truth/pose", rr.Arrows2D(origins=origin, vectors=vector,
                                                   colors=(40, 90, 230), radii=1.5))  # fmt: skip
        if moved:
            self._extend("truth", pose, colour=(40, 90, 230))
        self.logged["truth"] += 1

    def _extend(self, name: str, pose: np.ndarray, colour: tuple[int, int, int]) -> None:
        path = self._paths[name]
        path.append(tuple(self.to_pixels(pose[:2])[0]))
        del path[: max(0, len(path) - self.params.max_path_points)]
        if len(path) >= 2:
            self.rec.log(f"map/{name}/path", rr.LineStrips2D([path], colors=colour, radii=0.8))

    def particles(self, msg: ParticleCloud) -> None:
        self._time(msg.header.stamp_ns)
        poses = np.asarray(msg.poses, dtype=np.float64)
        step = max(1, math.ceil(poses.shape[0] / self.params.max_particles))
        self.rec.log("map/particles", rr.Points2D(self.to_pixels(poses[::step, :2]),
                                                  radii=1.0, colors=(200, 30, 200)))  # fmt: skip
        self.logged["particles"] += 1

    def scan(self, msg: ProbeScan) -> None:
        """The strongest reading of ``msg`` against the map's spectrum at the estimate."""
        usable = msg.has_spectrum.any() and msg.axis.same_as(self.map.axis)
        if self._estimate is None or not usable:
            return
        rows = np.flatnonzero(msg.has_spectrum)
        k = rows[int(np.argmax(np.asarray(msg.spectra)[rows].sum(axis=1)))]
        angle = self._estimate[2] + float(msg.bearings[k])
        hit = self.map.cast_rays(self._estimate[None, :2], np.array([angle]), self.params.max_range)
        self._time(int(msg.stamps_ns[k]))
        observed = self.preprocessor.apply(np.asarray(msg.spectra[k], dtype=np.float64))
        label = f"observed (bearing {float(msg.bearings[k]):.2f} rad)"
        self._series("spectrum/observed", observed, label, (230, 60, 60))
        material = int(hit.material[0])
        if material >= 0:
            name = self.map.materials[int(hit.legend[0])].name
            self._series("spectrum/map", self._library[material], f"map: {name}", (40, 90, 230))
        else:
            self.rec.log("spectrum/map", rr.Clear(recursive=False))
        self.logged["spectrum"] += 1

    def _series(self, path: str, values: np.ndarray, label: str, colour) -> None:
        axis = self.map.axis.wavenumbers
        peak = float(np.max(values)) if values.size and np.max(values) > 0 else 1.0
        height = _SPECTRUM_HEIGHT * (self.map.axis.max - self.map.axis.min)
        strip = np.column_stack([axis, -values / peak * height])  # 2-D views point y down
        self.rec.log(path, rr.LineStrips2D([strip], colors=colour, labels=label, radii=0.6))

    def diagnostics(self, msg: Diagnostics) -> None:
        for name in _DIAGNOSTICS:
            if name in msg.counters:
                self.rec.log(f"diagnostics/{name}", rr.Scalars(float(msg.counters[name])))
        self.logged["diagnostics"] += 1


def run_viewer(
    bus_config: BusConfig,
    params: ViewerParams,
    stop: threading.Event,
    name: str = "viewer",
    ready: Callable[[Viewer], None] | None = None,
) -> Viewer:
    """Serve until ``stop`` is set; returns the viewer (its ``logged`` counts)."""
    viewer = Viewer(MaterialMap.load(params.map), params)
    viewer.start()
    inbox: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
    try:
        with open_session(bus_config) as bus:
            subs = _declare(bus, inbox)
            scans = subs[keys.PROBE_SCAN]
            bus.liveliness_token(name)
            log.info("%s ready on %s (rrd=%s, serve=%s)", name, bus.root, params.rrd, params.serve)
            if ready is not None:
                ready(viewer)
            while not stop.is_set():
                _drain(viewer, inbox, scans)
            _drain(viewer, inbox, scans, wait=False)
            log.info("%s stopped; counters %s", name, {k: s.counters() for k, s in subs.items()})
    finally:
        viewer.close()
    return viewer


def _declare(bus: Bus, inbox: queue.SimpleQueue) -> dict[str, Any]:
    """Subscriptions by key; the probe/scan one is a ring (read by ``_drain``)."""
    subs: dict[str, Any] = {}
    for key, msg_type, kind in ((keys.LOC_POSE, PoseEstimate, "pose"),
                                (keys.LOC_PARTICLES, ParticleCloud, "particles"),
                                (keys.SIM_TRUTH, Truth, "truth"),
                                (keys.LOC_DIAGNOSTICS, Diagnostics, "diagnostics")):  # fmt: skip
        subs[key] = bus.subscribe(key, msg_type, lambda msg, kind=kind: inbox.put((kind, msg)))
    # Only the latest scan matters for the spectrum panel: older ones are dropped.
    subs[keys.PROBE_SCAN] = bus.subscribe_ring(keys.PROBE_SCAN, ProbeScan, capacity=1)
    return subs


def _drain(viewer: Viewer, inbox: queue.SimpleQueue, scans: Any, wait: bool = True) -> None:
    try:
        items = [inbox.get(timeout=_POLL_S) if wait else inbox.get_nowait()]
    except queue.Empty:
        items = []
    while True:
        try:
            items.append(inbox.get_nowait())
        except queue.Empty:
            break
    now = time.monotonic()
    for kind, msg in items:
        try:
            if kind == "truth":
                viewer.truth(msg, now)
            else:
                getattr(viewer, kind)(msg)
        except Exception:  # a bad message must not stop the viewer
            log.exception("viewer: logging a %s failed", kind)
    scan = scans.try_get()
    if scan is not None:
        try:
            viewer.scan(scan)
        except Exception:
            log.exception("viewer: logging a scan failed")
