"""Bad payloads (issue 7, item 1): a fuzzer beside a running sim deployment.

deploy/sim.yaml runs under the supervisor on loopback (localiser, probe, odometry, recorder,
viewer). Once the localiser has converged, a fuzzer session publishes 100,000 invalid
payloads (20,000 in the suite; mutations of valid encoded messages: truncations, bit flips, wrong schema version,
wrong field values, other message types, wrong encodings, random bytes, oversized) on every key
a service subscribes to, and sends malformed requests to every queryable. Each payload is
checked locally to be one the receiver must reject (a mutation that still decodes is drawn
again), and is published reliably with CongestionControl.BLOCK, so every one is delivered and
the counts are exact: each service's rejected counters must grow by exactly what was sent to
its keys. Nothing may crash, restart or stall, and the pose must stay converged.

A body field the codec does not know is not invalid (docs/data-evolution.md: a newer writer's
field is ignored, except on requests), so no category adds one; a mutation that happens to
leave only such a change decodes and is drawn again like any other still-valid mutation
(``test_the_fuzzers_payloads_are_ones_the_receivers_reject`` checks this without a deployment).
"""

from __future__ import annotations

import ast
import hashlib
import os
import re
import threading
import time
from collections import Counter
from pathlib import Path

import msgpack
import numpy as np
import pytest
import yaml

from raspectloc_common import codec, keys
from raspectloc_common import messages as m
from raspectloc_common.bus import BusConfig, open_session
from raspectloc_common.errors import CodecError
from raspectloc_common.spectra import SpectralAxis
from services.supervisor.local import local_sim_deployment
from tests.services.deploy_helpers import Supervisor

SEED = 20261214
N_PAYLOADS = 100_000 if os.environ.get("RASPECTLOC_RELIABILITY_OUT") else 20_000
"""The issue's 100,000 when benchmarks/reliability.py runs the test for the report; 20,000 in
the suite (every category of every key still many times over; the suite's budget is 10 min)."""
N_QUERIES = 400  # per queryable
PUBLISH_S = 12.0  # spread the payloads over this long (pauses between batches)
BIG_OVERSIZED = 2  # oversized payloads per key of a type whose limit is in MiB

SERVICES = ("localiser", "probe", "odometry", "recorder", "viewer")
# Key -> (type it carries, services of sim.yaml that subscribe to it besides the recorder).
DATA_KEYS = {
    keys.PROBE_SCAN: (m.ProbeScan, ("localiser", "viewer")),
    keys.ODOM: (m.Odometry, ("localiser",)),
    keys.SIM_CLOCK: (m.Clock, ("probe",)),
    keys.SIM_TRUTH: (m.Truth, ("viewer",)),
    keys.LOC_POSE: (m.PoseEstimate, ("viewer",)),
    keys.LOC_PARTICLES: (m.ParticleCloud, ("viewer",)),
    keys.LOC_DIAGNOSTICS: (m.Diagnostics, ("viewer",)),
}
QUERY_KEYS = {
    keys.SRV_LOC_SET_POSE: (m.SetPoseRequest, "localiser", "set_pose"),
    keys.SRV_LOC_GLOBAL: (m.GlobalLocaliseRequest, "localiser", "global"),
    keys.SRV_LOC_STATUS: (m.StatusRequest, "localiser", "status"),
    keys.SRV_PROBE_CONFIG: (m.ProbeConfigRequest, "probe", None),
}
CATEGORIES = ("truncated", "bit_flip", "wrong_version", "bad_field", "other_type",
              "wrong_encoding", "random_bytes", "oversized")  # fmt: skip


# ---------------------------------------------------------------- payload generation


def _examples() -> dict[type, m.Message]:
    """One valid message per type (small), the seeds of the mutations."""
    axis = SpectralAxis.linear(200.0, 2000.0, 16)
    pose, cov = m.Pose2D(1.0, 2.0, 0.5), np.eye(3) * 0.01
    h = m.Header(seq=7, stamp_ns=123_456_789, frame="map")
    msgs = [
        m.ProbeScan(header=h, stamps_ns=np.arange(4, dtype=np.int64), bearings=np.zeros(4),
                    ranges=np.ones(4), spectra=np.ones((4, 16)), has_spectrum=np.ones(4, bool),
                    axis=axis, integration_time_s=0.1, laser_power_mw=1.0, probe_id="sim"),
        m.Odometry(header=h, pose=pose, twist=m.Twist2D(0.1, 0.0, 0.0), covariance=cov),
        m.Truth(header=h, pose=pose), m.Clock(header=h, sim_time_ns=5),
        m.PoseEstimate(header=h, pose=pose, covariance=cov, particle_count=10, converged=True,
                       update_stamp_ns=9),
        m.ParticleCloud(header=h, poses=np.zeros((5, 3)), weights=np.ones(5)),
        m.Diagnostics(header=h, service="x", counters={"a": 1, "b": 2.5}),
        m.SetPoseRequest(header=h, pose=pose, covariance=cov),
        m.GlobalLocaliseRequest(header=h), m.StatusRequest(header=h),
        m.StatusReply(header=h, service="x", state="running", pose=pose, counters={"a": 1}),
        m.ProbeConfigRequest(header=h, integration_time_s=0.5, laser_power_mw=None),
        m.ProbeConfigReply(header=h, probe_id="p", integration_time_s=1.0, laser_power_mw=2.0),
        m.Ack(header=h, message="ok"), m.ErrorReply(header=h, code="bad_request", message="x"),
        m.ReplayControlRequest(header=h, command="status"),
        m.ReplayControlReply(header=h, state="paused", published=1, total=2),
        m.MapRequest(header=h),
        m.MapReply(header=h, source="r.mcap:map.tar", media_type="application/x-tar",
                   archive=b"tar", sha256=hashlib.sha256(b"tar").hexdigest()),
        m.LidarScan(header=h, angles=np.linspace(-3.0, 3.0, 8), ranges=np.full(8, 2.0),
                    range_min=0.1, range_max=12.0, mount=pose, sensor_id="sim-lidar"),
    ]  # fmt: skip
    out = {type(msg): msg for msg in msgs}
    assert set(out) == set(m.MESSAGE_TYPES.values()), "a message type has no fuzz seed"
    return out


_JUNK = ("x", -1, 2**64 - 1, 1e300, [float("nan"), 0.0, 0.0], None, {}, b"\xff" * 7, [1, 2], True,
         {"dtype": "<f8", "shape": [2], "data": b"\x00"}, {"dtype": "|O", "shape": [], "data": b""})  # fmt: skip


class Fuzzer:
    """Seeded invalid payloads for a key of type ``cls``: (category, encoding, bytes)."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.examples = _examples()
        self.encoded = {cls: codec.encode(msg) for cls, msg in self.examples.items()}
        self.redrawn = 0

    def payload(self, cls: type[m.Message], category: str) -> tuple[str, bytes]:
        """An (encoding, payload) of ``category`` that a ``cls`` receiver must reject."""
        while True:
            encoding, data = self._draw(cls, category)
            if rejected_by(cls, encoding, data):
                return encoding, data
            self.redrawn += 1  # e.g. a bit flip inside a float: still a valid message

    def _draw(self, cls: type[m.Message], category: str) -> tuple[str, bytes]:
        rng, valid = self.rng, self.encoded[cls]
        if category == "truncated":
            return cls.ENCODING, valid[: int(rng.integers(0, len(valid)))]
        if category == "bit_flip":
            data = bytearray(valid)
            for pos in rng.integers(0, len(data), int(rng.integers(1, 9))):
                data[pos] ^= 1 << int(rng.integers(0, 8))
            return cls.ENCODING, bytes(data)
        if category in ("wrong_version", "bad_field"):
            wire = msgpack.unpackb(valid, raw=False)
            if category == "wrong_version":
                wire["header"]["v"] = [0, 2, 99, -1, "1", None, 1.0][int(rng.integers(0, 7))]
            else:
                part = wire["body"] if wire["body"] and rng.random() < 0.8 else wire["header"]
                name = list(part)[int(rng.integers(0, len(part)))]
                part[name] = _JUNK[int(rng.integers(0, len(_JUNK)))]
            return cls.ENCODING, msgpack.packb(wire, use_bin_type=True)
        if category == "other_type":
            others = [t for t in self.encoded if t is not cls]
            other = others[int(rng.integers(0, len(others)))]
            encoding = cls.ENCODING if rng.random() < 0.5 else other.ENCODING
            return encoding, self.encoded[other]
        if category == "wrong_encoding":
            wrong = ("zenoh/bytes", cls.ENCODING[:-1] + "2", "application/msgpack;raspectloc.Nope/1",
                     "text/plain")  # fmt: skip
            return wrong[int(rng.integers(0, len(wrong)))], valid
        if category == "random_bytes":
            return cls.ENCODING, rng.bytes(int(rng.integers(0, 2048)))
        if category == "oversized":  # a plausible start (a 3-entry map), then padding
            extra = int(rng.integers(1, 1024))
            return cls.ENCODING, b"\x83" + rng.bytes(cls.MAX_BYTES + extra - 1)
        raise ValueError(f"category: unknown {category!r}")


def rejected_by(cls: type[m.Message], encoding: str, data: bytes) -> bool:
    """Whether a typed subscriber or queryable of ``cls`` rejects this (bus.Subscription)."""
    if encoding != cls.ENCODING:
        return True
    try:
        codec.decode_as(cls, data)
    except CodecError:
        return True
    return False


def recorder_rejects(key: str, encoding: str, data: bytes) -> bool:
    """Whether the recorder rejects this: it decodes by the sample's encoding, and on a key of
    ``keys.DATA_TYPES`` the message must moreover be that key's type."""
    try:
        cls = codec.type_for_encoding(encoding)
        codec.decode(data, cls)
    except CodecError:
        return True
    expected = keys.DATA_TYPES.get(key)
    return expected is not None and cls is not expected


def test_the_fuzzers_payloads_are_ones_the_receivers_reject():
    # Fast (no deployment): every category of every type yields payloads the codec rejects
    # (with the rule that unknown body fields are ignored on data, refused on requests), and
    # an added unknown field alone is indeed not a rejection on data, so the exact counts of
    # the run above never count one.
    fuzzer = Fuzzer(SEED)
    for cls in m.MESSAGE_TYPES.values():
        for category in CATEGORIES:
            n = 1 if category == "oversized" else 25
            if category == "oversized" and cls.MAX_BYTES > 1024 * 1024:
                continue  # the big types' oversized payloads are slow to draw; same code path
            for _ in range(n):
                encoding, data = fuzzer.payload(cls, category)
                assert rejected_by(cls, encoding, data), (cls, category)
        wire = msgpack.unpackb(fuzzer.encoded[cls], raw=False)
        wire["body"]["field_from_a_newer_writer"] = 1
        extra = msgpack.packb(wire, use_bin_type=True)
        assert rejected_by(cls, cls.ENCODING, extra) is (cls in codec.MUST_UNDERSTAND), cls
        key = next((k for k, t in keys.DATA_TYPES.items() if t is cls), None)
        if key is not None:
            assert not recorder_rejects(key, cls.ENCODING, extra), key
    assert fuzzer.redrawn < 0.2 * 25 * len(CATEGORIES) * len(m.MESSAGE_TYPES)


def plan(rng: np.random.Generator, n: int) -> list[tuple[str, str]]:
    """(key, category) of each payload: keys and categories evenly mixed; few big oversized."""
    out = []
    data_keys = list(DATA_KEYS)
    for key in data_keys:
        big = DATA_KEYS[key][0].MAX_BYTES > 1024 * 1024
        out += [(key, "oversized")] * (BIG_OVERSIZED if big else 100)
    small = [c for c in CATEGORIES if c != "oversized"]
    k = rng.integers(0, len(data_keys), n - len(out))
    c = rng.integers(0, len(small), n - len(out))
    out += [(data_keys[i], small[j]) for i, j in zip(k, c, strict=True)]
    return [out[i] for i in rng.permutation(len(out))]


# ---------------------------------------------------------------- the run


def _deployment(tmp_path: Path) -> tuple[Path, str, str]:
    robot = f"fz{os.getpid()}x{time.monotonic_ns() % 10**9}"
    # Real time: on 2 shared cores the simulated probe falls seconds behind at higher speeds
    # under the fuzzing's load (its scans are then skipped as stale, by policy).
    data, endpoint = local_sim_deployment(robot, viewer=True, speed=1.0)
    # Back along the corridor once more: the run outlasts the fuzzing (116 s of sim time).
    data["scenario"]["route"]["waypoints"] = [[1.5, 7.5], [30.0, 7.5], [12.0, 7.5]]
    path = tmp_path / "deployment.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path, endpoint, f"rsl/{robot}"


class Watch:
    """Poses, truth and the localiser's diagnostics, as the fuzzer's session sees them."""

    def __init__(self, bus) -> None:
        self.lock = threading.Lock()
        self.poses: list[tuple[float, int, float, float]] = []  # (arrival, stamp, x, y)
        self.truth: list[tuple[int, float, float]] = []
        self.diag: dict = {}
        bus.subscribe(keys.LOC_POSE, m.PoseEstimate, self._pose)
        bus.subscribe(keys.SIM_TRUTH, m.Truth, self._truth)
        bus.subscribe(keys.LOC_DIAGNOSTICS, m.Diagnostics, self._diag)

    def _pose(self, msg) -> None:
        with self.lock:
            self.poses.append((time.monotonic(), msg.header.stamp_ns, msg.pose.x, msg.pose.y))

    def _truth(self, msg) -> None:
        with self.lock:
            self.truth.append((msg.header.stamp_ns, msg.pose.x, msg.pose.y))

    def _diag(self, msg) -> None:
        if msg.service == "localiser":
            with self.lock:
                self.diag = dict(msg.counters)

    def error_m(self, last: int = 3) -> float:
        """Largest position error of the last ``last`` poses within the truth received so far
        (inf if fewer). Poses between filter updates carry the newest odometry's stamp, which
        may be a tick ahead of the newest truth to arrive: those wait for the next check."""
        with self.lock:
            poses, truth = list(self.poses), sorted(self.truth)
        if len(truth) < 2:
            return float("inf")
        t = np.array(truth, dtype=np.float64)
        inside = [p for p in poses if t[0, 0] <= p[1] <= t[-1, 0]][-last:]
        if len(inside) < last:
            return float("inf")
        errs = [np.hypot(x - np.interp(stamp, t[:, 0], t[:, 1]),
                         y - np.interp(stamp, t[:, 0], t[:, 2])) for _, stamp, x, y in inside]  # fmt: skip
        return float(max(errs))

    def counter(self, name: str, default=0):
        with self.lock:
            return self.diag.get(name, default)


def _publish_all(bus, fuzzer: Fuzzer, todo, sent: Counter, recorder: Counter, stop) -> None:
    """Publish ``todo`` reliably (BLOCK), in batches spread over PUBLISH_S."""
    pubs: dict[tuple[str, str], object] = {}
    batches = max(1, int(PUBLISH_S / 0.05))
    size = -(-len(todo) // batches)
    start = time.monotonic()
    for b in range(batches):
        for key, category in todo[b * size : (b + 1) * size]:
            cls = DATA_KEYS[key][0]
            encoding, data = fuzzer.payload(cls, category)
            pub = pubs.get((key, encoding))
            if pub is None:
                pub = pubs[(key, encoding)] = bus.raw_publisher(key, encoding, block=True)
            pub.put(data)
            sent[(key, category)] += 1
            recorder[key] += recorder_rejects(key, encoding, data)
        if stop.is_set():
            return
        delay = start + (b + 1) * PUBLISH_S / batches - time.monotonic()
        if delay > 0:
            time.sleep(delay)


def _query_all(bus, fuzzer: Fuzzer, replies: Counter, stop: threading.Event) -> None:
    """N_QUERIES malformed requests per queryable; count the outcomes (ErrorReply codes)."""
    try:
        _queries(bus, fuzzer, replies, stop)
    except Exception as err:  # reported through the counts (the assertion names it)
        replies[("querier", type(err).__name__, str(err)[:80])] += 1


def _queries(bus, fuzzer: Fuzzer, replies: Counter, stop: threading.Event) -> None:
    import zenoh

    small = [c for c in CATEGORIES if c != "oversized"]
    for i in range(N_QUERIES):
        if stop.is_set():
            return
        for key, (cls, _service, _name) in QUERY_KEYS.items():
            category = "oversized" if i % 50 == 0 else small[i % len(small)]
            encoding, data = fuzzer.payload(cls, category)
            got = bus._session.get(bus.key(key), payload=data,
                                   encoding=zenoh.Encoding(encoding), timeout=5.0)  # fmt: skip
            outcome = "no_reply"
            for reply in got:
                if reply.ok is not None:
                    outcome = "ok"
                else:
                    err = codec.decode_as(m.ErrorReply, reply.err.payload.to_bytes())
                    outcome = err.code
                break
            replies[(key, category, outcome)] += 1


def _stop_counters(lines: list[str], service: str) -> dict:
    """The counters a probe or viewer logs when it stops ('stopped; counters {...}')."""
    for line in lines:
        if line.startswith(f"[{service}]") and "stopped; counters " in line:
            return ast.literal_eval(line.split("stopped; counters ", 1)[1].strip())
    raise AssertionError(f"no stop line from {service}:\n" + "\n".join(lines[-30:]))


def _recorder_rejected(lines: list[str]) -> dict[str, int]:
    for line in lines:
        if line.startswith("[recorder]") and "stopped:" in line:
            stats = ast.literal_eval(line[line.index("{") : line.rindex("}") + 1])
            return {k[len("rejected/") :]: int(v) for k, v in stats.items() if "rejected/" in k}
    raise AssertionError("no stop line from the recorder:\n" + "\n".join(lines[-30:]))


def _fuzz_during_run(sup: Supervisor, endpoint: str, root: str) -> dict:
    """Wait for convergence, fuzz, let the counters settle; what was sent and seen."""
    fuzzer, fuzzer_q = Fuzzer(SEED), Fuzzer(SEED + 1)
    todo = plan(fuzzer.rng, N_PAYLOADS)
    r = {"sent": Counter(), "replies": Counter(), "recorder_expected": Counter()}
    stop = threading.Event()
    config = BusConfig(mode="client", connect=(endpoint,), root=root)
    with open_session(config) as bus:
        watch = Watch(bus)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and watch.error_m() > 0.3:
            time.sleep(0.1)
        r["error_before"] = watch.error_m()
        assert r["error_before"] <= 0.3, "no convergence:\n" + "\n".join(sup.lines[-30:])
        r["baseline"], n_before, t_fuzz = dict(watch.diag), len(watch.poses), time.monotonic()
        querier = threading.Thread(target=_query_all, args=(bus, fuzzer_q, r["replies"], stop))
        querier.start()
        try:
            _publish_all(bus, fuzzer, todo, r["sent"], r["recorder_expected"], stop)
            querier.join(60)
        finally:
            stop.set()
        r["fuzz_s"] = time.monotonic() - t_fuzz
        r["alive"] = {s: bus.alive(s, timeout=2.0) for s in SERVICES}
        # Every payload was delivered reliably; wait for the localiser's counters to show it.
        r["want"] = want = {
            k: sum(n for (kk, _), n in r["sent"].items() if kk == k) for k in DATA_KEYS
        }
        settle = time.monotonic() + 20
        while time.monotonic() < settle and (
            watch.counter("payloads_rejected_scan") < want[keys.PROBE_SCAN]
            or watch.counter("payloads_rejected_odom") < want[keys.ODOM]
        ):
            time.sleep(0.1)
        time.sleep(1.5)  # a few more poses after the fuzzing
        r["error_after"], r["diag"] = watch.error_m(), dict(watch.diag)
        with watch.lock:
            r["pose_arrivals"] = [p[0] for p in watch.poses[n_before:]]
    r["redrawn"] = fuzzer.redrawn + fuzzer_q.redrawn
    return r


def _figures(r: dict, lines: list[str], elapsed: float) -> dict:
    per_category: Counter = Counter()
    for (_key, category), n in r["sent"].items():
        per_category[category] += n
    diag, base = r["diag"], r["baseline"]
    arrivals = r["pose_arrivals"]
    return dict(
        payloads_sent=sum(r["sent"].values()), queries_sent=sum(r["replies"].values()),
        payloads_per_category=dict(per_category), payloads_per_key=r["want"],
        payloads_per_key_and_category={f"{k} {c}": n for (k, c), n in sorted(r["sent"].items())},
        mutations_redrawn_because_still_valid=r["redrawn"],
        fuzz_duration_s=round(r["fuzz_s"], 1), test_duration_s=round(elapsed, 1),
        payload_rate_per_s=round(sum(r["sent"].values()) / r["fuzz_s"]),
        localiser_rejected={k: v for k, v in diag.items() if "_rejected" in k},
        probe_counters=_stop_counters(lines, "probe"),
        viewer_counters=_stop_counters(lines, "viewer"),
        recorder_rejected=_recorder_rejected(lines),
        recorder_expected_rejected=dict(r["recorder_expected"]),
        query_outcomes={f"{k} {c} {o}": n for (k, c, o), n in sorted(r["replies"].items())},
        pose_error_before_m=round(r["error_before"], 3),
        pose_error_after_m=round(r["error_after"], 3),
        poses_during_fuzz=len(arrivals),
        largest_pose_gap_during_fuzz_s=round(float(np.max(np.diff(arrivals), initial=0)), 2),
        scans_dropped_ring_before=base.get("scans_dropped_ring"),
        scans_dropped_ring_after=diag.get("scans_dropped_ring"),
        scans_processed_during=diag.get("scans_processed", 0) - base.get("scans_processed", 0),
        services_alive_after=r["alive"],
    )  # fmt: skip


@pytest.mark.slow
@pytest.mark.reliability
def test_fuzzing_every_key_and_queryable_during_a_run(tmp_path, reliability_figures):
    path, endpoint, root = _deployment(tmp_path)
    started = time.monotonic()
    sup = Supervisor(path, tmp_path / "run")
    try:
        sup.wait_for_line(r"\[supervisor\] localiser started", 60)
        r = _fuzz_during_run(sup, endpoint, root)
        assert sup.stop(timeout=60) == 0, "\n".join(sup.lines[-40:])
    finally:
        sup.stop()
    lines = sup.lines
    fig = _figures(r, lines, time.monotonic() - started)
    reliability_figures.update(fig)
    starts = Counter(re.findall(r"\[supervisor\] (\w+) started", "\n".join(lines)))
    trouble = [ln for ln in lines if re.search(r"\[supervisor\].*(died|restart|hung|gave up)", ln)]
    assert not trouble and all(starts[s] == 1 for s in SERVICES), (starts, trouble)
    assert all(r["alive"].values()), r["alive"]
    assert fig["payloads_sent"] >= N_PAYLOADS
    # The pose kept coming (the update gate and scans dropped under load space the poses by
    # up to ~2 s here, 6.4 s once on a slow CI run; a stalled loop would leave a gap of the
    # whole fuzzing, ~20 s).
    assert fig["poses_during_fuzz"] >= 10 and fig["largest_pose_gap_during_fuzz_s"] < 10.0
    assert fig["scans_processed_during"] > 0
    assert r["error_after"] < 0.5, f"lost the pose: {r['error_after']:.2f} m"
    # Exact counts: every payload was delivered (reliable, BLOCK) and had to be rejected;
    # the valid traffic of the run itself is never rejected (baseline 0).
    diag, base, want = r["diag"], r["baseline"], r["want"]
    assert base.get("payloads_rejected", 0) == 0 and base.get("requests_rejected", 0) == 0
    assert diag["payloads_rejected_scan"] == want[keys.PROBE_SCAN]
    assert diag["payloads_rejected_odom"] == want[keys.ODOM]
    assert diag["payloads_rejected"] == want[keys.PROBE_SCAN] + want[keys.ODOM]
    for key, (_cls, _service, short) in QUERY_KEYS.items():
        outcomes: Counter = Counter()
        for (k, _category, outcome), n in r["replies"].items():
            outcomes[outcome] += n if k == key else 0
        assert outcomes == {"bad_request": N_QUERIES}, (key, outcomes)
        if short is not None:
            assert diag[f"requests_rejected_{short}"] == N_QUERIES
    probe, viewer = fig["probe_counters"], fig["viewer_counters"]
    assert probe[keys.SRV_PROBE_CONFIG]["rejected"] == N_QUERIES
    assert probe[keys.SIM_CLOCK]["rejected"] == want[keys.SIM_CLOCK]
    for key, (_cls, subscribers) in DATA_KEYS.items():
        if "viewer" in subscribers:
            assert viewer[key]["rejected"] == want[key], (key, viewer[key])
        assert fig["recorder_rejected"].get(key, 0) == r["recorder_expected"][key], key
