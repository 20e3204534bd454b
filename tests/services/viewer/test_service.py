"""The viewer on a real loopback Zenoh: what it logs reaches an .rrd that rerun reads back."""

from __future__ import annotations

import signal
import threading

import numpy as np
import pytest
import rerun.chunk as rrc

from raspectloc_common import keys
from raspectloc_common.bus import BusConfig
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.messages import (
    Header,
    ParticleCloud,
    Pose2D,
    PoseEstimate,
    ProbeScan,
    Truth,
)
from services.cli import main
from services.viewer.service import Viewer, ViewerParams, run_viewer
from tests.services.viewer.conftest import HOTEL, wait_for, write_config

POSE = (3.0, 7.5, 0.3)


def _messages(grid_map: MaterialMap, stamp_ns: int):
    pose = Pose2D(*POSE)
    estimate = PoseEstimate(header=Header(stamp_ns=stamp_ns, frame="map"), pose=pose,
                            covariance=np.eye(3) * 0.01, particle_count=50, converged=True,
                            update_stamp_ns=stamp_ns)  # fmt: skip
    rng = np.random.default_rng(0)
    cloud = ParticleCloud(header=Header(stamp_ns=stamp_ns), poses=np.array(POSE) +
                          rng.normal(0, 0.2, (50, 3)), weights=np.full(50, 0.02))  # fmt: skip
    truth = Truth(header=Header(stamp_ns=stamp_ns), pose=Pose2D(3.1, 7.5, 0.25))
    r = 5
    spectra = np.repeat(grid_map.spectra[:1] * 1000.0, r, axis=0)
    scan = ProbeScan(stamps_ns=np.full(r, stamp_ns), bearings=np.linspace(-1, 1, r),
                     ranges=np.full(r, np.nan), spectra=spectra, has_spectrum=np.ones(r, bool),
                     axis=grid_map.axis, integration_time_s=0.01, laser_power_mw=100.0)  # fmt: skip
    return [(keys.LOC_POSE, estimate), (keys.LOC_PARTICLES, cloud), (keys.SIM_TRUTH, truth),
            (keys.PROBE_SCAN, scan)]  # fmt: skip


def _entities(path) -> set[str]:
    return set(rrc.RrdReader(path).store().schema().entity_paths())


def test_logs_every_kind_to_a_readable_rrd(router, endpoint, root, tmp_path):
    rrd = tmp_path / "out.rrd"
    grid_map = MaterialMap.load(HOTEL)
    params = ViewerParams(map=str(HOTEL), rrd=str(rrd))
    bus_config = BusConfig(mode="client", connect=(endpoint,), root=root)
    stop, ready, holder = threading.Event(), threading.Event(), {}

    def on_ready(viewer):
        holder["viewer"] = viewer
        ready.set()

    thread = threading.Thread(target=run_viewer, args=(bus_config, params, stop),
                              kwargs={"ready": on_ready}, daemon=True)  # fmt: skip
    thread.start()
    try:
        assert ready.wait(20.0) and router.wait_alive("viewer", 10.0)
        stamp = [1_000_000_000]

        def publish():
            stamp[0] += 200_000_000
            for key, msg in _messages(grid_map, stamp[0]):
                router.publish(key, msg, block=True)

        def logged_all():
            logged = holder["viewer"].logged
            # Two poses at least: a path is drawn from its second point on.
            return logged["pose"] >= 2 and all(
                logged[k] > 0 for k in ("particles", "truth", "spectrum")
            )

        # Publish until every kind is logged: routes take a moment to appear after the token.
        assert wait_for(logged_all, 10.0, action=publish, every=0.1), holder["viewer"].logged
    finally:
        stop.set()
        thread.join(10.0)
    assert not thread.is_alive()
    entities = _entities(rrd)
    expected = {"/map", "/map/materials", "/map/particles", "/map/estimate/pose",
                "/map/estimate/path", "/map/truth/pose", "/spectrum/observed", "/spectrum/map"}  # fmt: skip
    assert expected <= entities, entities


def test_pixels_follow_the_flipped_grid():
    grid_map = MaterialMap.load(HOTEL)
    viewer = Viewer(grid_map, ViewerParams(map=str(HOTEL), rrd="unused.rrd"))
    rng = np.random.default_rng(1)
    xy = rng.uniform([0, 0], [grid_map.width * 0.05, grid_map.height * 0.05], (500, 2))
    uv = viewer.to_pixels(xy)
    cells = grid_map.world_to_cell(xy)
    flipped = grid_map.legend_id[::-1]
    for (u, v), (col, row) in zip(uv, cells, strict=True):  # per point, from the definition
        assert int(np.floor(u)) == col
        assert flipped[int(np.floor(v)), int(np.floor(u))] == grid_map.legend_id[row, col]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_subprocess_stops_on_a_signal_and_leaves_a_readable_file(
    router, endpoint, root, tmp_path, services, sig
):
    rrd = tmp_path / "sub" / "run.rrd"
    cfg = write_config(tmp_path / "viewer.yaml", endpoint, root, "viewer", {"map": str(HOTEL)})
    viewer = services("viewer", cfg, "--rrd", str(rrd))
    assert router.wait_alive("viewer", 30.0), viewer.log()
    assert viewer.stop(sig=sig) == 0, viewer.log()
    assert {"/map", "/map/materials"} <= _entities(rrd)


@pytest.mark.parametrize(
    ("body", "extra", "message"),
    [({"map": str(HOTEL), "colour": 1}, ["--rrd", "x.rrd"], "unknown key 'colour'"),
     ({"map": str(HOTEL)}, [], "nothing to do"),
     ({"map": str(HOTEL), "grpc_port": 70000}, ["--serve"], "grpc_port")],
)  # fmt: skip
def test_bad_config_is_one_line_and_exit_2(tmp_path, capsys, body, extra, message):
    cfg = write_config(tmp_path / "v.yaml", "tcp/127.0.0.1:7447", "test/x", "viewer", body)
    assert main(["viewer", "--config", str(cfg), *extra]) == 2
    err = capsys.readouterr().err
    assert message in err and "v.yaml" in err and len(err.strip().splitlines()) == 1
