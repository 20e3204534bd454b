"""A clean stop loses no message: every message published during a run is in the recording.

deploy/sim.yaml without the viewer (sim odometry + sim probe + localiser + recorder) is stopped
with SIGINT mid-route. Two independent accounts of what was published:

- a witness: a Zenoh session of this test, subscribed to every data key from the moment the
  recorder is ready until the supervisor has exited, keeps (key, seq, stamp) of each message;
- the producers' sequence numbers: odometry, truth and scans count from 0, the localiser's
  poses, particles and diagnostics from 1; the recorded ones must have no gap.

Every witnessed message must be in the recording (0 lost). The localiser publishes its last
diagnostics while it stops, and the producers publish up to their SIGINT: a recorder stopped
at the same time as the others (the supervisor before its ordered stop) misses them.
"""

from __future__ import annotations

import os
import time
from collections import Counter, defaultdict
from pathlib import Path

import pytest
import yaml

from raspectloc_common import codec
from raspectloc_common.bus import BusConfig, RawSample, open_session
from raspectloc_common.recording import iter_messages
from services.supervisor.local import local_sim_deployment
from tests.services.deploy_helpers import Supervisor

FROM_ZERO = ("odom", "sim/truth", "probe/scan")
"""Keys whose producer numbers its messages 0, 1, 2, ... from the start of its run."""
COUNTED = (*FROM_ZERO, "loc/pose", "loc/particles", "loc/diagnostics")


def _deployment(tmp_path: Path) -> tuple[Path, str, str]:
    robot = f"stop{os.getpid()}x{time.monotonic_ns() % 10**9}"
    data, endpoint = local_sim_deployment(robot, viewer=False, speed=2.0)
    data["services"]["localiser"]["config"]["filter"] = {"particles": 300}
    # A loaded machine may leave the localiser seconds behind (at speed 4 and load 10 it
    # refused every scan as stale and published no pose): late scans are still processed.
    data["services"]["localiser"]["config"]["max_scan_age_s"] = 60.0
    path = tmp_path / "deployment.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path, endpoint, f"rsl/{robot}"


class Witness:
    """Every message on the root's data keys: (key suffix, seq, stamp) in arrival order."""

    def __init__(self, root: str) -> None:
        self.prefix = root + "/"
        self.seen: list[tuple[str, int, int]] = []

    def on_sample(self, sample: RawSample) -> None:
        msg = codec.decode(sample.payload, codec.type_for_encoding(sample.encoding))
        topic = sample.key.removeprefix(self.prefix)
        self.seen.append((topic, msg.header.seq, msg.header.stamp_ns))

    def count(self, topic: str) -> int:
        return sum(1 for t, *_ in self.seen if t == topic)


@pytest.mark.reliability
def test_no_message_is_lost_at_a_clean_stop(tmp_path, reliability_figures) -> None:
    path, endpoint, root = _deployment(tmp_path)
    witness = Witness(root)
    sup = Supervisor(path, tmp_path / "run")
    try:
        sup.wait_for_line(r"\[supervisor\] recorder ready", 60)
        bus_cfg = BusConfig(mode="client", connect=(endpoint,), root=root)
        with open_session(bus_cfg) as bus:
            bus.subscribe_raw("**", witness.on_sample)
            sup.wait_for_line(r"\[supervisor\] odometry ready", 60)
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline and witness.count("loc/pose") < 10:
                time.sleep(0.05)  # driving, scanning and localising: well inside the route
            assert witness.count("loc/pose") >= 10, "\n".join(sup.lines[-30:])
            t_sigint = time.monotonic()
            status = sup.stop(timeout=60)  # SIGINT to `raspectloc up`, mid-route
            stop_s = time.monotonic() - t_sigint
    finally:
        sup.stop()
    out = "\n".join(sup.lines)
    assert status == 0, out[-3000:]
    assert "stopped (SIGINT received); exit 0" in out and "odometry ended" not in out

    recorded: dict[str, set[tuple[int, int]]] = defaultdict(set)
    per_key: Counter[str] = Counter()
    for m in iter_messages(tmp_path / "run" / "recording.mcap"):
        recorded[m.topic].add((m.message.header.seq, m.message.header.stamp_ns))
        per_key[m.topic] += 1
    lost = [(t, s, st) for t, s, st in witness.seen if (s, st) not in recorded[t]]
    published = Counter(t for t, *_ in witness.seen)
    gaps = {}
    for topic in COUNTED:
        seqs = sorted({s for s, _ in recorded[topic]})
        assert seqs, f"nothing recorded on {topic}"
        first = 0 if topic in FROM_ZERO else seqs[0]
        gaps[topic] = len(set(range(first, seqs[-1] + 1)) - set(seqs))
    reliability_figures.update(
        published_witnessed=dict(published),
        recorded=dict(per_key),
        lost=len(lost),
        seq_gaps=gaps,
        stop_s=round(stop_s, 2),
    )
    assert not lost, f"{len(lost)} published messages not in the recording: {lost[:10]}"
    assert not any(gaps.values()), f"sequence gaps in the recording: {gaps}"
    for topic in COUNTED:
        assert published[topic] > 0, f"the witness saw nothing on {topic}"
