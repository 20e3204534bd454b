"""Export a recording to other formats.

  raspectloc export rosbag2 RECORDING.mcap OUT [--force] [--distribution jazzy|kilted]
                            [--map MAPDIR] [--quiet]

rosbag2: OUT becomes a new rosbag2 folder (metadata.yaml and one MCAP file: profile ros2, CDR
payloads, each type's definition embedded) for ros2 bag, Foxglove, RViz or rosbags:

  odom           -> /odom            nav_msgs/msg/Odometry
  loc/pose       -> /amcl_pose       geometry_msgs/msg/PoseWithCovarianceStamped
                    /tf              tf2_msgs/msg/TFMessage (map -> odom, with each pose)
  loc/particles  -> /particle_cloud  geometry_msgs/msg/PoseArray
  probe/scan     -> /raman_scan      raspectloc_msgs/msg/RamanScan (ours, definition embedded)
  lidar/scan     -> /scan            sensor_msgs/msg/LaserScan
  sim/truth      -> /sim/truth       geometry_msgs/msg/PoseStamped
  the map        -> /map             nav_msgs/msg/OccupancyGrid (once; --map, else the map the
                                     recording carries as map.tar)

Bag times are the recording's receive times; header stamps are the messages' own. Messages that
cannot be decoded or converted are counted in the summary, not fatal. Exit status 0, 1 when
the recording is damaged (the bag holds what came before the damage), 2 on bad input (e.g. OUT
exists without --force). Read a bag back with `raspectloc localise --recording OUT --map DIR`.
See docs/rosbag2.md.

Examples:
  raspectloc export rosbag2 run.mcap run_bag
  raspectloc export rosbag2 run.mcap run_bag --force --map maps/hotel
"""

from __future__ import annotations

import argparse
from pathlib import Path

FORMATS = ("rosbag2",)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="format", required=True, metavar="FORMAT")
    p = sub.add_parser(
        "rosbag2",
        help="a rosbag2 folder (MCAP storage, CDR) for ROS 2 tools and Foxglove",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("recording", type=Path, help="recording IN.mcap (or the base name of splits)")
    p.add_argument("out", type=Path, help="rosbag2 folder to create")
    p.add_argument(
        "--force", action="store_true",
        help="replace OUT if it exists (only a rosbag2 folder, an empty folder or a file)",
    )  # fmt: skip
    p.add_argument(
        "--distribution", choices=("jazzy", "kilted"), default="jazzy",
        help="ROS 2 distribution whose type definitions are embedded (default jazzy; the "
        "types written here are the same in both)",
    )  # fmt: skip
    p.add_argument(
        "--map", type=Path, metavar="MAPDIR",
        help="material map folder for /map (default: the map the recording carries, if any)",
    )  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    return {"rosbag2": _rosbag2}[args.format](args)


def _rosbag2(args: argparse.Namespace) -> int:
    from raspectloc_common.material_map import MaterialMap
    from raspectloc_common.rosbag2 import export_rosbag2
    from services.tools._progress import progress_reporter

    grid_map = MaterialMap.load(args.map) if args.map is not None else None
    with progress_reporter("exporting", enabled=not args.quiet) as progress:
        result = export_rosbag2(
            args.recording, args.out, distribution=args.distribution, grid_map=grid_map,
            force=args.force, progress=progress,
        )  # fmt: skip
    print_summary(result)
    return 1 if result.damage else 0


def print_summary(result) -> None:
    """Messages per topic, then what was left out and why."""
    from raspectloc_common.rosbag2 import describe_skipped

    print(
        f"wrote {result.path}: rosbag2 (MCAP, CDR, {result.distribution} definitions), "
        f"{result.written} messages from {result.read} recorded"
    )
    topics = sorted(result.counts)
    width = max([len(t) for t in topics] + [5])
    type_width = max([len(result.types[t]) for t in topics] + [4])
    print(f"  {'topic':<{width}}  {'type':<{type_width}}  {'messages':>8}")
    for topic in topics:
        print(f"  {topic:<{width}}  {result.types[topic]:<{type_width}}  {result.counts[topic]:>8}")
    print(f"map: {result.map_source or 'none (the recording carries no map.tar; give --map)'}")
    if result.not_exported:
        left = ", ".join(f"{k} {n}" for k, n in sorted(result.not_exported.items()))
        print(f"not exported (no ROS 2 counterpart): {left}")
    if result.poses_without_tf:
        print(f"poses without /tf (no odometry before them): {result.poses_without_tf}")
    if result.skipped:
        print(f"skipped: {describe_skipped(result.skipped)}")
    if result.damage:
        print(f"recording damaged: {result.damage}")
