"""A small world with known wall materials for the ``map learn`` tests, and its mapping run.

Two rooms, 6 m x 4 m at 0.1 m: the robot drives along the middle of the left one; column 40 is
a brick wall that hides the right room, whose walls are never observed. Left room: bottom
wall brick with a steel run (cols 25-35: steel is in no library), top wall brick with a wood
door (cols 10-17) and a glass run (cols 28-37), left wall wood. Library: brick, wood, glass.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from raspectloc_common import codec, keys
from raspectloc_common import messages as m
from raspectloc_common.material_map import Material, MaterialMap
from raspectloc_common.sim.presets import load_preset
from raspectloc_common.sim.scenario import Scenario
from raspectloc_common.spectra import SpectralAxis
from raspectloc_common.trajectory import Trajectory

AXIS = SpectralAxis.linear(150.0, 1700.0, 200)
NAMES = ("brick", "wood", "glass", "steel")
COLOURS = ((200, 60, 0), (0, 160, 0), (0, 120, 255), (90, 90, 160))
H, W = 40, 60
LIBRARY = ("brick", "wood", "glass")


def peaks(*centres: float) -> np.ndarray:
    x = AXIS.wavenumbers
    return 1000.0 * sum(np.exp(-0.5 * ((x - c) / 15.0) ** 2) for c in centres) + 20.0


SPECTRA = np.vstack([peaks(400, 900), peaks(600, 1300), peaks(1000, 1500), peaks(300, 750, 1600)])


def world_map() -> MaterialMap:
    lid = np.full((H, W), -1)
    lid[:, 0] = 1  # left wall wood (its corners are the rows')
    lid[:, 40] = 0  # the wall that hides the right room
    lid[:, W - 1] = 2
    lid[0, :] = 0
    lid[H - 1, :] = 0
    lid[0, 25:36] = 3  # steel, in no library
    lid[H - 1, 10:18] = 1  # a wood door
    lid[H - 1, 28:38] = 2  # glass
    lid[0, 41:] = 1  # right room: never seen
    mats = [Material(n, c, i) for i, (n, c) in enumerate(zip(NAMES, COLOURS, strict=True))]
    return MaterialMap(0.1, (0.0, 0.0, 0.0), lid, mats, SPECTRA, NAMES, AXIS)


def library_map() -> MaterialMap:
    """The library as a (one-cell) map folder's: brick, wood, glass with their colours."""
    lid = np.array([[0, 1, 2]])
    mats = [Material(n, COLOURS[i], i) for i, n in enumerate(LIBRARY)]
    return MaterialMap(0.1, (0.0, 0.0, 0.0), lid, mats, SPECTRA[:3], LIBRARY, AXIS)


def occupancy_map(world: MaterialMap) -> MaterialMap:
    """``world`` stripped to its occupancy: every obstacle of material unknown, no library."""
    lid = np.where(world.occupied, 0, -1)
    return MaterialMap(world.resolution, world.origin, lid, [Material("unknown", (0, 0, 0), None)],
                       np.zeros((0, AXIS.n)), [], AXIS)  # fmt: skip


def truth(duration: float = 4.0) -> Trajectory:
    t = np.linspace(0.0, duration, int(duration * 10) + 1)
    x = 1.0 + 0.5 * t
    y = 2.0 + 0.3 * np.sin(t)
    return Trajectory(t + 100.0, np.column_stack([x, y, 0.2 * t]), "truth")


def scenario(world: MaterialMap | None = None, bearings: int = 121) -> Scenario:
    preset = load_preset("paper")
    preset = dataclasses.replace(preset, scan=dataclasses.replace(preset.scan, bearings=bearings))
    world = world_map() if world is None else world
    return Scenario.build(world, truth(), preset, seed=3, with_ranges=True)


def write_recording(path: Path, sc: Scenario, truth_key: bool = True,
                    loc_pose: Trajectory | None = None) -> Path:  # fmt: skip
    """The scenario's probe scans (and its truth on sim/truth, ``loc_pose`` on loc/pose)."""
    from raspectloc_common.recording import RecordingWriter

    items = []
    for i, r in enumerate(sc.scans()):
        stamps = np.round(r.stamps * 1e9).astype(np.int64)
        msg = m.ProbeScan(header=m.Header(seq=i, stamp_ns=int(stamps.max())), stamps_ns=stamps,
                          bearings=r.bearings, ranges=r.ranges,
                          spectra=np.where(r.has_spectrum[:, None], r.spectra, 0.0),
                          has_spectrum=r.has_spectrum, axis=r.axis, integration_time_s=0.01,
                          laser_power_mw=100.0)  # fmt: skip
        items.append((int(stamps.max()), keys.PROBE_SCAN, msg))
    if truth_key:
        for i, (t, p) in enumerate(zip(sc.truth.stamps, sc.truth.poses, strict=True)):
            ns = int(round(t * 1e9))
            items.append((ns, keys.SIM_TRUTH, m.Truth(header=m.Header(seq=i, stamp_ns=ns),
                                                      pose=m.Pose2D(*p))))  # fmt: skip
    if loc_pose is not None:
        for i, (t, p) in enumerate(zip(loc_pose.stamps, loc_pose.poses, strict=True)):
            ns = int(round(t * 1e9))
            est = m.PoseEstimate(header=m.Header(seq=i, stamp_ns=ns), pose=m.Pose2D(*p),
                                 covariance=np.eye(3) * 1e-4, particle_count=100,
                                 converged=True, update_stamp_ns=ns)  # fmt: skip
            items.append((ns, keys.LOC_POSE, est))
    items.sort(key=lambda it: it[0])
    with RecordingWriter(path) as w:
        for ns, key, msg in items:
            w.write(key, type(msg).ENCODING, codec.encode(msg), ns, ns)
    return path
