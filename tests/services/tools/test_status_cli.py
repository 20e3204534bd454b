"""raspectloc status: a reply is printed by group (or as JSON); no reply is exit 1, naming the key."""

from __future__ import annotations

import json

from raspectloc_common import keys
from raspectloc_common.messages import Pose2D, StatusReply, StatusRequest
from services.cli import main
from services.tools.status_cli import render

REPLY = StatusReply(
    service="localiser", state="running", converged=True, pose=Pose2D(1.5, 7.25, 0.5),
    counters={"scans_received": 12, "scans_rejected_stale": 3, "payloads_rejected_scan": 2,
              "scan_gap_max_s": 10.25, "latency_receipt_to_pose_p99_s": 0.031, "particles": 1000},
)  # fmt: skip


def test_render_groups_counters_under_headings():
    lines = render(REPLY)
    assert lines[0] == "localiser: running, converged"
    assert "x 1.500 m, y 7.250 m, yaw 0.500 rad" in lines[1]
    text = "\n".join(lines)
    order = [text.index(h) for h in ("  scans", "  rejected payloads", "  input gaps", "  latency",
                                     "  other")]  # fmt: skip
    assert order == sorted(order)
    assert text.index("scans_rejected_stale") < text.index("  rejected payloads")
    assert text.index("particles") > text.index("  other")


def test_status_prints_the_localisers_reply(net, capsys):
    endpoint, root, hub = net
    asked = []
    hub.queryable(keys.SRV_LOC_STATUS, StatusRequest, lambda r: asked.append(r) or REPLY)
    assert main(["status", "--connect", endpoint, "--root", root, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert asked and out["converged"] is True and out["pose"] == [1.5, 7.25, 0.5]
    assert out["counters"]["scans_rejected_stale"] == 3


def test_no_localiser_is_exit_1_naming_the_key(net, capsys):
    endpoint, root, _ = net
    assert main(["status", "--connect", endpoint, "--root", root, "--timeout", "0.5"]) == 1
    assert "srv/loc/status" in capsys.readouterr().err


def test_bad_timeout_is_exit_2(capsys):
    assert main(["status", "--timeout", "0"]) == 2
    assert "--timeout" in capsys.readouterr().err
