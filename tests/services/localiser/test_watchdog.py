"""The localiser's loop watchdog on a real loopback Zenoh: a stuck main loop loses its health
token; idle waits, waits for odometry and long honest updates do not.

The supervisor's side (a token lost for HUNG_GRACE_S while the process runs: SIGKILL and
restart) is tested with a service that withdraws its token in
tests/services/supervisor/test_runner.py::test_hung_service_is_detected_and_restarted and
with SIGSTOP in tests/services/test_process_faults.py; the watchdog makes a stuck loop look
exactly like that to the supervisor, which this test checks through its health watch.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import pytest

from raspectloc_common import keys
from raspectloc_common.messages import Diagnostics, Header, Odometry, Pose2D, ProbeScan
from services.localiser.params import load_config
from services.localiser.service import LocaliserService
from services.supervisor.runner import HUNG_GRACE_S
from tests.services.localiser.conftest import HOTEL, wait_for, write_config

STALL_S = 1.0
"""Short for the test (the default is 5 s); every wait below is at least twice as long."""
ODOMETRY_TIMEOUT_S = 2.5
DETECT_BOUND_S = STALL_S + 1.0


class Health:
    """The localiser's health token as the supervisor's watch sees it, with arrival times."""

    def __init__(self, bus) -> None:
        self.lock = threading.Lock()
        self.events: list[tuple[bool, float]] = []
        bus.watch_health(self._on)

    def _on(self, service: str, up: bool) -> None:
        if service == "localiser":
            with self.lock:
                self.events.append((up, time.monotonic()))

    def ups(self) -> list[bool]:
        with self.lock:
            return [up for up, _ in self.events]

    def first_after(self, up: bool, t0: float) -> float | None:
        with self.lock:
            return next((t for u, t in self.events if u == up and t >= t0), None)


def _scan(axis, t0: float, t1: float, seq: int, readings: int = 5) -> ProbeScan:
    stamps = np.rint(np.linspace(t0, t1, readings) * 1e9).astype(np.int64)
    return ProbeScan(
        header=Header(seq=seq, stamp_ns=int(stamps[-1]), frame="robot"), stamps_ns=stamps,
        bearings=np.linspace(-1.0, 1.0, readings), ranges=np.full(readings, np.nan),
        spectra=np.zeros((readings, axis.n)), has_spectrum=np.zeros(readings, dtype=bool),
        axis=axis, integration_time_s=0.01, laser_power_mw=100.0,
    )  # fmt: skip


def _odometry(bus, t_end: float) -> None:
    for j, t in enumerate(np.arange(0.0, t_end + 1e-9, 0.02)):
        msg = Odometry(header=Header(seq=j, stamp_ns=int(round(t * 1e9)), frame="odom"),
                       pose=Pose2D(3.0, 7.5, 0.0))  # fmt: skip
        bus.publish(keys.ODOM, msg, block=True)


def _counter(diags: list, name: str) -> int:
    return int(diags[-1].counters.get(name, 0)) if diags else 0


@pytest.mark.reliability
def test_a_stuck_main_loop_loses_the_health_token(
    router, endpoint, root, tmp_path, caplog, reliability_figures
):
    body = {"map": str(HOTEL), "filter": {"particles": 200}, "lockstep": False,
            "initial": {"mode": "gaussian", "pose": [3.0, 7.5, 0.0], "sigma": [0.2, 0.2, 0.2]},
            "odometry_timeout_s": ODOMETRY_TIMEOUT_S, "watchdog_stall_s": STALL_S}  # fmt: skip
    cfg = write_config(tmp_path / "loc.yaml", endpoint, root, "localiser", body)
    service = LocaliserService(load_config(cfg))
    health = Health(router)
    diags: list[Diagnostics] = []
    router.subscribe(keys.LOC_DIAGNOSTICS, Diagnostics, diags.append)
    release, entered = threading.Event(), []
    honest = service.engine.process_scan

    def slow_then_stuck(scan):
        entered.append(time.monotonic())
        if len(entered) == 1:
            time.sleep(0.6 * STALL_S)  # a long but honest update: must not be flagged
            return honest(scan)
        release.wait(30.0)  # the hung engine
        return None

    service.engine.process_scan = slow_then_stuck
    stop, ready = threading.Event(), threading.Event()
    thread = threading.Thread(target=service.run, args=(stop, ready.set), daemon=True)
    caplog.set_level(logging.INFO)
    thread.start()
    try:
        assert ready.wait(30.0)
        assert router.wait_alive("localiser", 10.0)
        time.sleep(2.5 * STALL_S)  # idle: no scans, no odometry
        assert health.ups() == [True]

        # A scan with no odometry waits ODOMETRY_TIMEOUT_S (> STALL_S) for it, then is dropped.
        router.publish(keys.PROBE_SCAN, _scan(service.map.axis, 0.1, 0.3, 0), block=True)
        assert wait_for(lambda: _counter(diags, "scans_dropped_odometry") == 1, 10.0)
        assert health.ups() == [True], "waiting for odometry was taken for a stuck loop"

        _odometry(router, 1.0)
        router.publish(keys.PROBE_SCAN, _scan(service.map.axis, 0.4, 0.6, 1), block=True)
        assert wait_for(lambda: _counter(diags, "scans_processed") == 1, 10.0)
        assert health.ups() == [True], "a 0.6 stall_s update was taken for a stuck loop"

        router.publish(keys.PROBE_SCAN, _scan(service.map.axis, 0.7, 0.9, 2), block=True)
        assert wait_for(lambda: len(entered) == 2, 10.0)
        t_stuck = entered[1]
        assert wait_for(lambda: health.first_after(False, t_stuck) is not None, 10.0)
        detection = health.first_after(False, t_stuck) - t_stuck
        assert STALL_S <= detection <= DETECT_BOUND_S, detection
        errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
        assert any("localiser: main loop stuck for 1." in e for e in errors), errors
        # The supervisor sees what it takes for hung: the process runs, the token stays gone
        # for HUNG_GRACE_S (and longer: until the loop ticks again).
        time.sleep(HUNG_GRACE_S + 0.5)
        assert thread.is_alive() and health.ups() == [True, False]
        assert service._watchdog.stalled and service._watchdog.stalls == 1

        t_release = time.monotonic()
        release.set()  # had the supervisor not killed it, the loop recovers its token
        assert wait_for(lambda: health.first_after(True, t_release) is not None, 10.0)
        assert "main loop ticked again after" in caplog.text
        assert health.ups() == [True, False, True]
        reliability_figures.update(
            injected="localiser engine process_scan blocked (in-process, loopback router)",
            stall_s=STALL_S,
            default_stall_s=5.0,
            detection_s=round(detection, 3),
            detection_bound_s=DETECT_BOUND_S,
            idle_s_not_flagged=2.5 * STALL_S,
            odometry_wait_s_not_flagged=ODOMETRY_TIMEOUT_S,
            long_update_s_not_flagged=0.6 * STALL_S,
            recovered_token_s=round(health.first_after(True, t_release) - t_release, 3),
        )
    finally:
        release.set()
        stop.set()
        thread.join(15.0)
    assert not thread.is_alive()
    assert not service._watchdog._thread.is_alive()
