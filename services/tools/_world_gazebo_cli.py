"""``raspectloc world import-gazebo SDF OUT --map MAPDIR ...``: a Gazebo world as a world folder.

``add_parser(subparsers)`` registers the action on ``world``'s sub-parsers (``world_cli``
calls it) and sets ``world_run=run``; ``run(args)`` imports and prints the summary.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from raspectloc_common.errors import ConfigError

_DESCRIPTION = """\
Cut an SDF 1.6 (Gazebo classic) world with the horizontal plane z = --height and paint the cut
on a grid with the map's origin and resolution, so the simulator can cast rays in a world that
is not the filter's map. Model poses, <state> poses and <state> scales are applied; box and
cylinder collisions are sliced, meshes are skipped (and counted). Each top-level model gets the
map material its name matches in the mapping file (first matching glob wins; no match:
'unknown', a material with a spectrum the map's library does not have). The world is then
registered to the map: the rigid (x, y, yaw) world -> map transform that puts the world's
obstacles on the map's (a robust distance-field fit over +-1.5 m, +-3 deg), unless --offset gives
it or --no-register turns it off. Nothing is written if anything fails.
"""

_MAPPING_HELP = """\
model-name -> material mapping (YAML): 'rules: [{pattern: GLOB, material: NAME}, ...]' and
'ignore: [GLOB, ...]' (default: the shipped CVSSP mapping, raspectloc_common/world/mappings/cvssp.yaml)
"""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``import-gazebo`` on ``subparsers`` (``set_defaults(world_run=run)``)."""
    p = subparsers.add_parser(
        "import-gazebo",
        help="an SDF (Gazebo) world cut at the probe's height, mapped and registered to a map",
        description=_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("sdf", metavar="SDF", help="SDF 1.6 world file (.sdf / .world)")
    p.add_argument("out", metavar="OUT", help="world folder to write (replaced if it exists)")
    p.add_argument("--map", required=True, metavar="MAPDIR",
                   help="map folder the world is registered to (its grid, legend and spectra)")  # fmt: skip
    p.add_argument("--materials", metavar="MAPPING.yaml", help=_MAPPING_HELP)
    p.add_argument("--height", type=float, default=0.3, metavar="M",
                   help="height of the horizontal cut above the floor [m] (default 0.3; the "
                        "authors' Raman sensor sat at about 0.79)")  # fmt: skip
    p.add_argument("--resolution", type=float, metavar="M",
                   help="cell size of the world [m] (default: the map's)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--offset", type=float, nargs=3, metavar=("X", "Y", "YAW"),
                   help="apply this world -> map transform [m, m, rad] instead of registering")  # fmt: skip
    g.add_argument("--no-register", action="store_true",
                   help="use the world's coordinates as they are (no transform)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(world_run=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Import, print the summary (text or JSON); 0 on success (errors propagate)."""
    from raspectloc_common.world.gazebo import import_gazebo

    if not math.isfinite(args.height):
        raise ConfigError(f"--height: must be finite, got {args.height}")
    if args.resolution is not None and not (math.isfinite(args.resolution) and args.resolution > 0):
        raise ConfigError(f"--resolution: must be finite and > 0, got {args.resolution}")
    if args.offset is not None and not all(math.isfinite(v) for v in args.offset):
        raise ConfigError(f"--offset: expected 3 finite numbers X Y YAW, got {args.offset}")
    summary = import_gazebo(
        args.sdf, args.out, args.map, mapping=args.materials, height_m=args.height,
        resolution=args.resolution, offset=None if args.offset is None else tuple(args.offset),
        register=not args.no_register,
    )  # fmt: skip
    if args.json:
        json.dump(summary.to_dict(), sys.stdout, indent=2)
        print()
    else:
        print("\n".join(summary.lines()))
    return 0
