"""The probe service with the serial driver against the pty emulator, over real Zenoh."""

from __future__ import annotations

import pytest

from raspectloc_common import keys
from raspectloc_common.messages import ProbeScan
from services.probe.emulator import EmulatorParams, ProbeEmulator
from tests.services.probe.harness import Collector, Health, Service, bus_section, router, wait_until


@pytest.fixture
def emulator(tmp_path):
    emu = ProbeEmulator(EmulatorParams(watchdog_ms=300.0), link=tmp_path / "probe").start()
    yield emu
    emu.stop()


def test_serial_probe_publishes_and_its_health_follows_the_instrument(tmp_path, emulator):
    config = {"bus": bus_section(), "probe": {"driver": "serial", "serial": {
        "port": emulator.port, "readings_per_scan": 4, "backoff_initial_s": 0.05, "backoff_max_s": 0.2}}}  # fmt: skip
    with router() as (bus, endpoint):
        health, scans = Health(bus), Collector()
        bus.subscribe(keys.PROBE_SCAN, ProbeScan, scans.callback("scan"))
        with Service("probe", config, tmp_path, endpoint, bus.root, "probe") as probe:
            wait_until(lambda: health.alive("probe"), 30, "probe health token")
            wait_until(lambda: len(scans.of("scan")) >= 2, 20, "scans from the instrument")
            first = scans.of("scan")[0]
            assert first.n_readings == 4 and first.probe_id
            assert not first.has_spectrum.any()  # the laser stays off until explicitly armed
            emulator.disconnect(1.0)
            wait_until(
                lambda: not health.alive("probe"), 10, "health token withdrawn while unplugged"
            )
            wait_until(lambda: health.alive("probe"), 15, "health token back after replug")
            count = len(scans.of("scan"))
            wait_until(lambda: len(scans.of("scan")) > count, 20, "scans after the replug")
            assert probe.stop() == 0, probe.output()
        assert "instrument down" in probe.output()
