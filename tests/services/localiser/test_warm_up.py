"""MaterialMcl.warm_up, which the localiser runs before it declares itself ready, covers every
compiled kernel its updates call: after it, the first updates of an engine fed as the service
feeds it (scans encoded, decoded and converted by ``engine_scan``) meet no kernel form numba has
not loaded yet. numba specialises a kernel on each argument's type, layout and read-only flag
(decoded arrays are read-only); each new form compiles on a fresh machine (1.8 s of the hotel
demo's first update before warm_up covered them all) and loads from the disk cache in a few ms
afterwards. The check reads numba's own dispatchers (their ``signatures``), in a process of its
own on two threads, so that the kernels' parallel forms are in play.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import REPO_ROOT

pytest.importorskip("numba")


def kernel_forms() -> dict[str, list[str]]:
    """Every compiled kernel of raspectloc_common loaded so far and the forms it has."""
    import numba

    forms = {}
    for module_name, module in list(sys.modules.items()):
        if module_name.startswith("raspectloc_common") and module is not None:
            for name, value in vars(module).items():
                if isinstance(value, numba.core.registry.CPUDispatcher):
                    forms[f"{module_name}.{name}"] = [str(s) for s in value.signatures]
    return forms


def first_updates_after_warm_up(particles: int, rotating: bool) -> dict[str, list[str]]:
    """The kernel forms the first updates loaded that warm_up had not (run in a subprocess)."""
    from raspectloc_common import codec
    from raspectloc_common.geometry import compose
    from raspectloc_common.mcl.filter import MaterialMcl
    from raspectloc_common.mcl.params import FilterParams
    from raspectloc_common.messages import Header, ProbeScan, integer_counts
    from raspectloc_common.sim.probe import ProbePhysicsParams, ProbeSimulator
    from raspectloc_common.spectra import PreprocessingParams, Preprocessor
    from services.localiser.feeder import engine_scan
    from tests.raspectloc_common.mcl.conftest import four_wall_room

    room = four_wall_room()
    params = FilterParams(particles=particles, update_min_d=0.2, update_min_a=0.2, threads=2)
    mcl = MaterialMcl(room, params, Preprocessor(PreprocessingParams(), room.axis), 0)
    mcl.warm_up()
    before = kernel_forms()
    probe = ProbeSimulator(room, ProbePhysicsParams())
    rng = np.random.default_rng(1)
    bearings = np.deg2rad(np.arange(-180.0, 180.0, 10.0))
    pose = np.array([2.0, 1.5, 0.0])
    mcl.initialise_gaussian(pose, np.array([0.5, 0.5, 0.5]))  # the first update is tempered
    for k in range(5):
        pose = compose(pose, np.array([0.3, 0.0, 0.1]))
        mcl.add_odometry(float(k), pose)
        readings = probe.read(np.repeat(pose[None], bearings.size, 0), bearings, rng)
        counts = np.where(readings.has_spectrum[:, None], readings.spectra, 0.0)  # NaN: none
        # A rotating probe's readings each at their own instant (within the odometry), a
        # sweep's all at the scan's.
        stamps = k - 0.5 + 0.5 * np.arange(bearings.size) / bearings.size if rotating and k else np.full(bearings.size, float(k))  # fmt: skip
        msg = ProbeScan(header=Header(stamp_ns=int(k * 1e9)), stamps_ns=(stamps * 1e9).astype(np.int64),
                        bearings=bearings, ranges=np.full(bearings.size, np.nan),
                        spectra=integer_counts(np.clip(np.rint(counts), 0, 65535)),
                        has_spectrum=readings.has_spectrum, axis=room.axis,
                        integration_time_s=0.01, laser_power_mw=100.0)  # fmt: skip
        mcl.process_scan(engine_scan(codec.decode_as(ProbeScan, codec.encode(msg)), room.axis))
    assert mcl.counters["updates"] >= 4 and mcl.counters["resamples"] >= 1, dict(mcl.counters)
    after = kernel_forms()
    return {k: [s for s in v if s not in before.get(k, [])] for k, v in after.items()
            if [s for s in v if s not in before.get(k, [])]}  # fmt: skip


# 20,000 particles on two threads: motion sampling, the rotating probe's cell listing and the
# shared panorama sums in their parallel forms (_kernels.PARALLEL_MIN and the others).
CASES = {"sweep": (300, False), "rotating": (300, True), "sweep-parallel": (20_000, False),
         "rotating-parallel": (20_000, True)}  # fmt: skip


def test_the_first_updates_meet_no_kernel_warm_up_did_not_load():
    # One process for the four cases (each its own engine): its imports are most of the time.
    code = (
        "import json; from tests.services.localiser.test_warm_up import CASES, "
        "first_updates_after_warm_up as f; "
        "print(json.dumps({k: f(*v) for k, v in CASES.items()}))"
    )
    env = {**os.environ, "NUMBA_NUM_THREADS": "2"}
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, env=env,
                          capture_output=True, text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    unwarmed = json.loads(done.stdout.strip().splitlines()[-1])
    assert unwarmed == dict.fromkeys(CASES, {}), f"kernels first met after warm_up: {unwarmed}"
