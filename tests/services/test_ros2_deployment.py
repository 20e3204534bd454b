"""deploy/ros2.yaml under `raspectloc up`, its router connected to a stand-in for rmw_zenohd.

The ROS side is a Zenoh router (what rmw_zenohd is) with the stand-in ROS 2 node as its client;
our supervisor's router connects to it as the file says. The probe (a serial head) is left out.
"""

from __future__ import annotations

import threading
import uuid

import pytest
import yaml

pytest.importorskip("rosbags")

from raspectloc_common import keys  # noqa: E402
from raspectloc_common.bus import BusConfig, QueryError, open_session  # noqa: E402
from raspectloc_common.messages import Odometry, StatusReply, StatusRequest  # noqa: E402
from tests.services import ros2_standin as ros  # noqa: E402
from tests.services.deploy_helpers import REPO, Supervisor, free_port  # noqa: E402
from tests.services.localiser.conftest import wait_for  # noqa: E402

pytestmark = pytest.mark.slow


def test_ros2_deployment_joins_the_ros_graph_through_its_router(tmp_path):
    ros_router = f"tcp/127.0.0.1:{free_port()}"
    ours = f"tcp/127.0.0.1:{free_port()}"
    root = f"test/{uuid.uuid4().hex[:12]}"
    data = yaml.safe_load((REPO / "deploy" / "ros2.yaml").read_text())
    data.pop("robot")
    data["root"] = root
    data["router"] = {"listen": [ours], "connect": [ros_router], "reconnect_max_s": 1}
    for name in ("probe", "recorder"):
        del data["services"][name]
    data["services"]["odometry"]["config"]["ros2"]["scan_topic"] = ""
    deployment = tmp_path / "ros2.yaml"
    deployment.write_text(yaml.safe_dump(data, sort_keys=False))

    with open_session(BusConfig(mode="router", listen=(ros_router,), root="ros/unused")):
        node = ros.StandInNode(ros_router)
        supervisor = Supervisor(deployment, tmp_path / "run")
        try:
            supervisor.wait_for_line(r"\[odometry\].*relaying ROS 2 /odom", 90.0)
            with open_session(BusConfig(mode="client", connect=(ours,), root=root)) as bus:
                got, lock = [], threading.Lock()

                def keep(msg):
                    with lock:
                        got.append(msg)

                bus.subscribe(keys.ODOM, Odometry, keep)
                # Both nodes are in the ROS graph as seen from the ROS router.
                nodes = lambda: {ros.parse_token(t)["node"] for t in node.tokens if "/NN/" in t}  # noqa: E731
                assert wait_for(lambda: {"raspectloc_localiser", "raspectloc_odometry"} <= nodes(),
                                10.0), node.tokens  # fmt: skip

                def publish_odometry():
                    node.publish("/odom", "nav_msgs/msg/Odometry",
                                 ros.odometry(10**9 * (len(got) + 1), 2.0, 7.5, 0.0))  # fmt: skip

                # ROS odometry crosses both routers onto our key.
                assert wait_for(lambda: len(got) >= 3, 15.0, action=publish_odometry, every=0.2)
                assert got[0].header.frame == "odom" and got[0].pose.x == 2.0

                # RViz's /initialpose restarts the localiser there.
                node.publish("/initialpose", "geometry_msgs/msg/PoseWithCovarianceStamped",
                             ros.initial_pose(2.0, 7.5, 0.0))  # fmt: skip
                status = []

                def ask():
                    try:
                        status.append(bus.query(keys.SRV_LOC_STATUS, StatusRequest(),
                                                StatusReply, 2.0))  # fmt: skip
                    except QueryError:
                        pass

                assert wait_for(
                    lambda: bool(status)
                    and status[-1].counters.get("ros2_initialpose_applied") == 1
                    and status[-1].counters.get("reinitialisations") == 1,
                    15.0, action=ask, every=0.5,
                ), status[-1].counters if status else "no status"  # fmt: skip
        finally:
            code = supervisor.stop()
            node.close()
    assert code == 0, "\n".join(supervisor.lines[-30:])
