"""A recording's own map on srv/map/get: replay --serve-map, and a localiser that asks for it."""

from __future__ import annotations

import hashlib
import io
import tarfile
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from raspectloc_common import codec, keys
from raspectloc_common import messages as m
from raspectloc_common.bus import BusConfig, QueryError
from raspectloc_common.errors import ConfigError, MapError
from raspectloc_common.map_archive import attached_map_archive, load_map_archive
from raspectloc_common.material_map import MaterialMap
from services.localiser.params import LocaliserConfig, LocaliserParams
from services.localiser.service import load_map
from tests.services.attached_map import FIXTURE, HOTEL, recording_with_map
from tests.services.recorder.helpers import client, start, stop, wait_for


def same_map(a: MaterialMap, b: MaterialMap) -> None:
    np.testing.assert_array_equal(a.material_id, b.material_id)
    np.testing.assert_array_equal(a.spectra, b.spectra)
    assert a.spectrum_names == b.spectrum_names


def serve(net, recording: Path, *extra: str):
    endpoint, root, hub = net
    proc = start("replay", str(recording), "--serve-map", "--paused", "--hold", "--name", "rp",
                 *extra, endpoint=endpoint, root=root)  # fmt: skip
    if not wait_for(lambda: hub.alive("rp", timeout=0.2) or proc.poll() is not None, 15):
        stop(proc)
        raise AssertionError("the replay did not come up")
    assert proc.poll() is None, proc.communicate()[1]
    return proc


def test_map_reply_refuses_an_archive_that_is_not_its_digest():
    data = b"not really a tar"
    good = m.MapReply(source="x", media_type="application/x-tar", archive=data,
                      sha256=hashlib.sha256(data).hexdigest())  # fmt: skip
    wire = codec.encode(good)
    assert codec.decode(wire, m.MapReply) == good
    damaged = wire.replace(b"really", b"REALLY")
    with pytest.raises(Exception, match="sha256"):
        codec.decode(damaged, m.MapReply)
    with pytest.raises(ValueError, match="64 lowercase hex"):
        m.MapReply(source="x", media_type="t", archive=data, sha256="abc")


def test_an_archive_without_a_map_or_escaping_its_folder_is_refused(tmp_path):
    with pytest.raises(MapError, match="where: cannot unpack"):
        load_map_archive(b"not a tar", "where")
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        info = tarfile.TarInfo("../../escape/map.yaml")
        info.size = 3
        tar.addfile(info, io.BytesIO(b"a: 1"[:3]))
    with pytest.raises(MapError, match="where"):
        load_map_archive(buf.getvalue(), "where")


def test_replay_serves_the_attached_map_byte_for_byte(net, tmp_path):
    endpoint, root, _ = net
    recording = recording_with_map(tmp_path)
    proc = serve(net, recording)
    try:
        with client(endpoint, root) as bus:
            reply = bus.query(keys.SRV_MAP_GET, m.MapRequest(), m.MapReply, timeout=5.0)
    finally:
        assert stop(proc)[0] == 0
    assert reply.archive == attached_map_archive(recording)
    assert reply.source == f"{recording}:map.tar"
    same_map(load_map_archive(reply.archive, "reply"), MaterialMap.load(HOTEL))


def test_replay_refuses_to_serve_a_map_the_recording_does_not_carry(net):
    endpoint, root, _ = net
    proc = start("replay", str(FIXTURE), "--serve-map", endpoint=endpoint, root=root)
    code, err = stop(proc, sig=0, timeout=30)
    assert code != 0
    assert f"serve_map: {FIXTURE} carries no map.tar attachment" in err


def _config(endpoint: str, root: str, timeout_s: float) -> LocaliserConfig:
    bus = BusConfig(mode="client", connect=(endpoint,), root=root)
    params = LocaliserParams(map_source="service", map_timeout_s=timeout_s, preset="probe36")
    return LocaliserConfig(bus=bus, params=params, filter=None, source=Path("test"))


def test_a_localiser_with_map_source_service_loads_the_served_map(net, tmp_path):
    endpoint, root, _ = net
    recording = recording_with_map(tmp_path)
    proc = serve(net, recording)
    try:
        grid_map, origin = load_map(_config(endpoint, root, 10.0))
    finally:
        stop(proc)
    assert origin == f"{recording}:map.tar via srv/map/get"
    same_map(grid_map, MaterialMap.load(HOTEL))


def test_no_map_server_is_a_clear_error_after_the_timeout(net):
    endpoint, root, _ = net
    t0 = time.monotonic()
    with pytest.raises(ConfigError, match=r"no map on .*srv/map/get within map_timeout_s = 1 s"):
        load_map(_config(endpoint, root, 1.0))
    assert time.monotonic() - t0 < 5.0


def test_map_source_folder_still_needs_a_map():
    with pytest.raises(ValueError, match="map: the material map folder is required"):
        LocaliserParams()
    LocaliserParams(map_source="service")  # no folder needed


def test_a_localiser_runs_on_a_replay_with_no_map_folder(net, tmp_path):
    """The user's path: replay a recording with its map served, a localiser with no map of
    its own localises on it."""
    endpoint, root, _ = net
    recording = recording_with_map(tmp_path)
    replay = serve(net, recording, "--rate", "2")
    config = tmp_path / "loc.yaml"
    body = {"map_source": "service", "preset": "probe36", "lockstep": True,
            "initial": {"mode": "gaussian", "pose": [1.5, 7.5, 0.0], "sigma": [0.2, 0.2, 0.1]}}
    config.write_text(yaml.safe_dump({"bus": {"mode": "client", "connect": [endpoint],
                                              "root": root}, "localiser": body}))  # fmt: skip
    loc = start("localiser", "--config", str(config), "--name", "loc", endpoint=endpoint, root=root)
    poses: list[m.PoseEstimate] = []
    try:
        with client(endpoint, root) as bus:
            bus.subscribe(keys.LOC_POSE, m.PoseEstimate, poses.append)
            assert wait_for(lambda: net[2].alive("loc", timeout=0.2) or loc.poll() is not None, 60)
            assert loc.poll() is None, stop(loc)[1]
            bus.query(keys.SRV_REPLAY_CONTROL, m.ReplayControlRequest(command="resume"),
                      m.ReplayControlReply, timeout=5.0)  # fmt: skip
            assert wait_for(lambda: sum(p.from_update for p in poses) >= 3, 30)
    finally:
        stop(replay)
        code, err = stop(loc)
    assert code == 0, err
    assert f"map: {recording}:map.tar via srv/map/get" in err
    last = [p for p in poses if p.from_update][-1]
    assert abs(last.pose.y - 7.5) < 0.5 and 1.0 < last.pose.x < 5.5


def test_query_error_is_what_the_bus_raises_without_a_server(net):
    endpoint, root, _ = net
    with client(endpoint, root) as bus, pytest.raises(QueryError):
        bus.query(keys.SRV_MAP_GET, m.MapRequest(), m.MapReply, timeout=0.5)
