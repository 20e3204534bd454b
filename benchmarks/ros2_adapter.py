"""Benchmark: what the ROS 2 adapter (rmw_zenoh formats) costs per message and adds in latency.

1. Conversion + CDR: for each message the services exchange with ROS 2 (nav_msgs/Odometry in,
   sensor_msgs/LaserScan in, PoseWithCovarianceStamped / TFMessage / PoseArray out,
   raspectloc_msgs/RamanScan out), the median time of our conversion plus rosbags'
   serialize_cdr (out) or deserialize_cdr plus our conversion (in), over ``--repeats`` calls.
2. Relay latency: a stand-in ROS 2 node (zenoh + rosbags, rmw_zenoh's formats; the test suite's
   ``tests/services/ros2_standin.py``) publishes nav_msgs/Odometry at ``--rate`` Hz for
   ``--seconds``, stamped with the wall clock; the ``ros2`` odometry source (in this process,
   its own session) relays it onto our ``odom`` key; a third session measures receipt minus
   stamp. All three sessions are clients of one loopback router, as in a deployment. Reported:
   p50/p90/p99/max and the count received.

Run: .venv/bin/python benchmarks/ros2_adapter.py [--repeats 2000] [--rate 50] [--seconds 20]
     [--out benchmarks/reports/<today>-ros2-adapter.md]
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib.metadata as md
import os
import platform
import socket
import statistics
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from raspectloc_common import keys, rosmsgs  # noqa: E402
from raspectloc_common.bus import BusConfig, open_session  # noqa: E402
from raspectloc_common.messages import (  # noqa: E402
    Header,
    Odometry,
    ParticleCloud,
    Pose2D,
    PoseEstimate,
    ProbeScan,
)
from raspectloc_common.ros2 import Attachment  # noqa: E402
from raspectloc_common.spectra import SpectralAxis  # noqa: E402
from services.odometry.ros2_source import Ros2Source, Ros2SourceParams  # noqa: E402
from tests.services import ros2_standin as ros  # noqa: E402


def timed(fn, repeats: int) -> float:
    """Median seconds of ``fn()`` over ``repeats`` calls (after 20 warm-up calls)."""
    for _ in range(20):
        fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples)


def conversion_rows(repeats: int) -> list[tuple[str, str, int, float]]:
    store = rosmsgs.typestore()
    gid = bytes(16)
    rows = []

    def out(name, typename, make):
        msg = make()
        data = bytes(store.serialize_cdr(msg, typename))

        def once():
            payload = bytes(store.serialize_cdr(make(), typename))
            Attachment(1, time.time_ns(), gid).encode()
            return payload

        rows.append((name, "out", len(data), timed(once, repeats)))

    def inbound(name, typename, msg, convert):
        data = bytes(store.serialize_cdr(msg, typename))

        def once():
            convert(store.deserialize_cdr(data, typename))

        rows.append((name, "in", len(data), timed(once, repeats)))

    inbound("nav_msgs/Odometry -> Odometry", "nav_msgs/msg/Odometry",
            ros.odometry(1_700_000_000_000_000_000, 1.0, 2.0, 0.3),
            rosmsgs.odometry_from_ros)  # fmt: skip
    n = 360
    scan = ros.T["sensor_msgs/msg/LaserScan"](
        header=ros.header(1, "laser"), angle_min=-np.pi, angle_max=np.pi,
        angle_increment=2 * np.pi / n, time_increment=0.0, scan_time=0.1, range_min=0.05,
        range_max=12.0, ranges=np.random.default_rng(0).uniform(0.1, 15, n).astype(np.float32),
        intensities=np.zeros(0, np.float32),
    )  # fmt: skip
    inbound(f"sensor_msgs/LaserScan ({n} beams) -> LidarScan", "sensor_msgs/msg/LaserScan",
            scan, lambda m: rosmsgs.lidar_from_ros(m, Pose2D(0.0, 0.0, 0.0)))  # fmt: skip
    est = PoseEstimate(header=Header(stamp_ns=1, frame="map"), pose=Pose2D(1.0, 2.0, 0.3),
                       covariance=np.eye(3) * 0.01, particle_count=1000, converged=True,
                       update_stamp_ns=2)  # fmt: skip
    out("PoseEstimate -> PoseWithCovarianceStamped",
        "geometry_msgs/msg/PoseWithCovarianceStamped", lambda: rosmsgs.pose_to_ros(store, est))
    out("map -> odom -> TFMessage", "tf2_msgs/msg/TFMessage",
        lambda: rosmsgs.transform_to_ros(store, 1, "map", "odom", np.array([1.0, 2.0, 0.3])))
    rng = np.random.default_rng(1)
    cloud = ParticleCloud(header=Header(stamp_ns=1, frame="map"),
                          poses=rng.normal(size=(1000, 3)).astype(np.float32),
                          weights=np.full(1000, 1e-3, np.float32))  # fmt: skip
    out("ParticleCloud (1000) -> PoseArray", "geometry_msgs/msg/PoseArray",
        lambda: rosmsgs.particles_to_ros(store, cloud))
    readings, bins = 36, 1024
    probe = ProbeScan(
        header=Header(stamp_ns=1, frame="robot"), stamps_ns=np.arange(readings),
        bearings=np.linspace(-np.pi, np.pi, readings), ranges=np.full(readings, np.nan),
        spectra=rng.poisson(800, (readings, bins)).astype(np.float32),
        has_spectrum=np.ones(readings, bool), axis=SpectralAxis.linear(200, 2000, bins),
        integration_time_s=0.05, laser_power_mw=100.0,
    )  # fmt: skip
    out(f"ProbeScan ({readings} x {bins}) -> RamanScan", rosmsgs.RAMAN_SCAN,
        lambda: rosmsgs.scan_to_ros(store, probe))
    return rows


def relay_latency(rate: float, seconds: float) -> dict:
    port = socket.socket()
    port.bind(("127.0.0.1", 0))
    endpoint = f"tcp/127.0.0.1:{port.getsockname()[1]}"
    port.close()
    root = f"bench/{uuid.uuid4().hex[:8]}"
    client = BusConfig(mode="client", connect=(endpoint,), root=root)
    latencies: list[float] = []
    lock = threading.Lock()

    def on_odom(msg: Odometry) -> None:
        now = time.time_ns()
        with lock:
            latencies.append((now - msg.header.stamp_ns) * 1e-9)

    with open_session(BusConfig(mode="router", listen=(endpoint,), root=root)):
        source = Ros2Source(Ros2SourceParams())
        stop = threading.Event()
        with open_session(client) as relay_bus, open_session(client) as ours:
            source.declare(relay_bus)
            thread = threading.Thread(target=source.run, args=(relay_bus, stop, True))
            thread.start()
            ours.subscribe(keys.ODOM, Odometry, on_odom)
            node = ros.StandInNode(endpoint)
            time.sleep(1.0)
            sent, period = 0, 1.0 / rate
            start = time.monotonic()
            cpu0 = time.process_time()
            while time.monotonic() - start < seconds:
                node.publish("/odom", "nav_msgs/msg/Odometry",
                             ros.odometry(time.time_ns(), 0.01 * sent, 0.0, 0.0))  # fmt: skip
                sent += 1
                time.sleep(max(0.0, start + sent * period - time.monotonic()))
            time.sleep(1.0)
            cpu = time.process_time() - cpu0
            stop.set()
            thread.join()
            node.close()
    lat = np.array(latencies) * 1e3
    return {
        "sent": sent, "received": int(lat.size), "p50_ms": float(np.percentile(lat, 50)),
        "p90_ms": float(np.percentile(lat, 90)), "p99_ms": float(np.percentile(lat, 99)),
        "max_ms": float(lat.max()), "cpu_s_per_msg": cpu / max(sent, 1),
    }  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=2000)
    parser.add_argument("--rate", type=float, default=50.0)
    parser.add_argument("--seconds", type=float, default=20.0)
    today = dt.date.today().isoformat()
    parser.add_argument("--out", type=Path,
                        default=Path(f"benchmarks/reports/{today}-ros2-adapter.md"))  # fmt: skip
    args = parser.parse_args()
    rows = conversion_rows(args.repeats)
    relay = relay_latency(args.rate, args.seconds)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()  # fmt: skip
    command = (f"python benchmarks/ros2_adapter.py --repeats {args.repeats} --rate {args.rate:g} "
               f"--seconds {args.seconds:g}")  # fmt: skip
    versions = ", ".join(f"{p} {md.version(p)}" for p in ("eclipse-zenoh", "rosbags", "numpy"))
    lines = [
        f"# ROS 2 adapter: conversion + CDR cost, relay latency ({today})", "",
        f"Command: `{command}`", "",
        f"Commit {commit}; {platform.node()}, {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores; Python {platform.python_version()}; {versions}; load average "
        f"at the end {os.getloadavg()[0]:.1f} (other work shared the machine when above 1).", "",
        "No ROS 2 installation: the ROS side is the test suite's stand-in node "
        "(`tests/services/ros2_standin.py`, rmw_zenoh's documented formats). Loopback only; "
        "one router, three client sessions (stand-in, relay, receiver) in one process.", "",
        "## Conversion + CDR per message (median over "
        f"{args.repeats} calls)", "",
        "| message | direction | CDR bytes | median [us] |", "|---|---|---|---|",
        *[f"| {n} | {d} | {b:,} | {t * 1e6:.1f} |" for n, d, b, t in rows], "",
        "out = our message -> rosbags message -> serialize_cdr + attachment; "
        "in = deserialize_cdr -> our message.", "",
        f"## Relay latency: nav_msgs/Odometry at {args.rate:g} Hz for {args.seconds:g} s", "",
        "Stamp (wall clock at the stand-in's publish) to receipt of our Odometry on `odom`, "
        "through the router twice (stand-in -> relay -> receiver).", "",
        "| sent | received | p50 [ms] | p90 [ms] | p99 [ms] | max [ms] | process CPU per message [ms] |",
        "|---|---|---|---|---|---|---|",
        f"| {relay['sent']} | {relay['received']} | {relay['p50_ms']:.2f} | {relay['p90_ms']:.2f} "
        f"| {relay['p99_ms']:.2f} | {relay['max_ms']:.2f} | {relay['cpu_s_per_msg'] * 1e3:.2f} |",
        "", "(The CPU figure is the whole process: stand-in, relay and receiver together.)", "",
        f"Rerun: `{command}`", "",
    ]  # fmt: skip
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
