"""Laser safety on each USB backend, through the vendors' code behind the USB fakes: off at
start, after a fault, when the service stops reading, when its session loses the router or the
router goes silent, on SIGINT and on SIGTERM (the real signal path of ``raspectloc probe``).

wasatch: the instrument's own laser (the fake's latch, set and read back over USB).
seabreeze: an Ocean spectrometer with its laser on a GPIO enable line (a fake gpiod module).
"""

from __future__ import annotations

import importlib.util
import os
import signal
import threading
import time
from contextlib import contextmanager

import pytest
import yaml

from services.probe.driver_api import DriverContext, SimClock
from tests.services.localiser.conftest import wait_for
from tests.services.probe.test_laser_pointing import _fake_gpiod

BACKENDS = [
    pytest.param("wasatch", marks=pytest.mark.skipif(
        importlib.util.find_spec("wasatch") is None, reason="wasatch not installed")),
    pytest.param("seabreeze", marks=pytest.mark.skipif(
        importlib.util.find_spec("seabreeze") is None, reason="seabreeze not installed")),
]  # fmt: skip
pytestmark = pytest.mark.skipif(importlib.util.find_spec("usb") is None, reason="no pyusb")

ENABLE_LINE = 17


class Rig:
    """One backend's fake instrument, its laser's observable state, its driver section."""

    def __init__(self, name: str, monkeypatch) -> None:
        self.name = name
        common = {"integration_time_s": 0.005, "readings_per_scan": 4, "call_margin_s": 5.0,
                  "reconnect_s": 0.05, "consumer_timeout_s": 0.5, "arm_laser_at_start": True,
                  "dark_every_s": 600.0}  # fmt: skip
        if name == "wasatch":
            from tests.services.probe.usb_fakes.wasatch import FakeWasatch, FakeWasatchBus

            self.device = FakeWasatch()
            FakeWasatchBus(self.device).install(monkeypatch)
            self.section = {**common, "device": {"laser_power_mw": 100.0},
                            "laser": {"kind": "integrated", "power_mw": 100.0}}  # fmt: skip
        else:
            from tests.services.probe.usb_fakes.ocean import FakeUSB2000Plus, FakeUSBBus

            self.device = FakeUSB2000Plus("USB2+F01234")
            FakeUSBBus().install(monkeypatch).plug(self.device)
            self.gpio = _fake_gpiod(monkeypatch)
            self.section = {**common, "device": {"laser_nm": 785.0},
                            "laser": {"kind": "gpio", "power_mw": 100.0,
                                      "gpio": {"enable_line": ENABLE_LINE}}}  # fmt: skip

    @property
    def laser_on(self) -> bool:
        if self.name == "wasatch":
            return bool(self.device.laser_latch)
        return self.gpio["values"].get(ENABLE_LINE) == 1

    def fail_next(self) -> None:
        if self.name == "wasatch":
            # The acquire command (a control transfer: wasatch retries and swallows a failed
            # bulk read, but raises on a failed command).
            self.device.fail_next(bRequest=0xAD)
        else:
            self.device.fail_next()

    def driver(self):
        from raspectloc_common.config import from_mapping
        from services.probe.drivers import DRIVERS

        spec = DRIVERS[self.name]
        return spec.build(from_mapping(spec.params, self.section, self.name),
                          DriverContext(SimClock()))  # fmt: skip


@pytest.fixture(params=BACKENDS)
def rig(request, monkeypatch):
    return Rig(request.param, monkeypatch)


def _read_until(driver, cond, timeout=5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        driver.read(0.05)
        if cond():
            return True
    return bool(cond())


def test_off_at_start_then_armed_only_as_configured(rig):
    if rig.name == "wasatch":
        rig.device.laser_latch = True  # left on by an earlier session
    section = dict(rig.section, arm_laser_at_start=False)
    rig.section = section
    driver = rig.driver()
    try:
        assert driver.wait_up(10.0), driver.last_error
        assert _read_until(driver, lambda: driver.counters["readings"] >= 2)
        assert not rig.laser_on and not driver.laser_emitting
        driver.arm_laser()
        assert rig.laser_on
    finally:
        driver.close()
    assert not rig.laser_on


def test_a_usb_fault_switches_the_laser_off_and_it_stays_off(rig):
    driver = rig.driver()
    try:
        assert _read_until(driver, lambda: rig.laser_on), driver.last_error
        rig.fail_next()
        assert _read_until(driver, lambda: driver.counters["faults"] >= 1)
        assert _read_until(driver, lambda: driver.up and driver.counters["connects"] >= 2)
        assert not rig.laser_on and not driver.laser_emitting  # not re-armed after a fault
    finally:
        driver.close()


def test_the_laser_goes_off_when_the_service_stops_reading(rig):
    driver = rig.driver()
    try:
        assert _read_until(driver, lambda: rig.laser_on), driver.last_error
        assert wait_for(lambda: not rig.laser_on, 5.0)  # nobody reads for 0.5 s
        assert driver.counters["laser_off_consumer_stuck"] == 1
    finally:
        driver.close()


def _config(tmp_path, endpoint, root, rig) -> str:
    path = tmp_path / "probe.yaml"
    path.write_text(yaml.safe_dump({
        "bus": {"mode": "client", "connect": [endpoint], "root": root},
        "probe": {"driver": rig.name, rig.name: rig.section},
    }))  # fmt: skip
    return str(path)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_the_probe_command_switches_the_laser_off_on_a_signal(rig, sig, tmp_path):
    from services.cli import main
    from tests.services.probe.harness import router

    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with router() as (hub, endpoint):
        config = _config(tmp_path, endpoint, hub.root, rig)
        sent = threading.Event()

        def signal_when_lit():
            if wait_for(lambda: rig.laser_on, 20.0):
                os.kill(os.getpid(), sig)
                sent.set()

        threading.Thread(target=signal_when_lit, daemon=True).start()
        try:
            code = main(["probe", "--config", config])
        finally:
            for s, handler in saved.items():
                signal.signal(s, handler)
    assert sent.is_set(), "the laser never came on"
    assert code == 0 and not rig.laser_on


@contextmanager
def _service_with_router_process(rig, caplog, **service_params):
    """``rig``'s probe service in a thread, a client of a router in its own process, once its
    laser is on and its session open: yields the router's process. The service is stopped at
    the end, also when an assertion failed (a service left running keeps its acquisition loop
    busy for the rest of the suite; seen: a later real-time test then failed too)."""
    from raspectloc_common.bus import BusConfig
    from raspectloc_common.config import from_mapping
    from services.probe import service
    from services.probe.drivers import DRIVERS
    from tests.services.probe.harness import router_process

    caplog.set_level("INFO", logger="services.probe.service")
    params = service.ProbeServiceParams(driver=rig.name, **service_params)
    driver_params = from_mapping(DRIVERS[rig.name].params, rig.section, rig.name)
    stop = threading.Event()
    thread = None
    try:
        with router_process() as (proc, endpoint, root):
            bus = BusConfig(mode="client", connect=(endpoint,), root=root)
            thread = threading.Thread(target=service.main,
                                      args=(params, driver_params, bus, "probe", stop))  # fmt: skip
            thread.start()
            # The driver arms the laser before the session opens: wait for both (a router
            # frozen before the session linked made the service fail to start, laser off).
            assert wait_for(lambda: rig.laser_on and "publishing on" in caplog.text, 20.0)
            yield proc
    finally:
        stop.set()
        if thread is not None:
            thread.join(15.0)
    assert not thread.is_alive() and not rig.laser_on


def test_the_laser_goes_off_when_the_session_loses_its_router(rig, caplog):
    """The router's process dies (SIGKILL: the kernel closes its sockets, as on a crash). Not
    an in-process router closed by the test: in two CI runs the laser was still on 5 s after
    such a close with nothing logged by the service; unexplained (the one Zenoh runtime that
    router and the service shared in one process is a guess), and no deployment has it."""
    with _service_with_router_process(rig, caplog) as router:
        router.kill()
        assert wait_for(lambda: not rig.laser_on, 5.0)  # the router is gone


def test_the_laser_goes_off_when_the_router_goes_silent_and_stays_off_when_it_answers_again(
    rig, caplog
):
    """A frozen router keeps its link open and says nothing: Zenoh would drop it only after the
    lease the router announced (10 s by default); the probe's own question (router_silence_s,
    1 s here) switches the laser off first, and it stays off when the router answers again.

    The service publishes without blocking here (``block=False``): a blocking publish into
    the frozen link stalls the loop once the socket's buffers fill, and the driver's stuck-loop
    watch (consumer_timeout_s) switches the laser off instead (seen in a CI run), which is
    test_the_laser_goes_off_when_the_service_stops_reading's case, not this one."""
    with _service_with_router_process(rig, caplog, router_silence_s=1.0, block=False) as router:
        router.send_signal(signal.SIGSTOP)
        frozen = time.monotonic()
        assert wait_for(lambda: not rig.laser_on, 5.0), "laser still on, router frozen"
        # 1 s of silence, plus up to one 0.5 s check period and the laser's switching
        assert time.monotonic() - frozen < 4.0
        assert "the router has not answered for" in caplog.text
        router.send_signal(signal.SIGCONT)
        assert wait_for(lambda: "bus session linked again" in caplog.text, 5.0)
        time.sleep(0.5)  # the loop keeps reading; nothing may switch the laser back on
        assert not rig.laser_on


@pytest.mark.skipif(importlib.util.find_spec("wasatch") is None, reason="wasatch not installed")
@pytest.mark.slow
def test_a_hung_usb_read_is_restarted_by_the_supervisor(tmp_path):
    """The real probe service under the real supervisor, its (fake) WP-785 wedged in a bulk read
    that never returns: the driver marks itself down at once, the health token goes, the
    supervisor kills and restarts the process, which reads again."""
    from tests.services.deploy_helpers import REPO, Supervisor, free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    probe = {
        "kind": "probe",
        "command": ["{python}", "-m", "tests.services.probe.hung_wasatch_probe"],
        "health_timeout_s": 30,
        "restart": {"policy": "on-failure", "limit": 2, "backoff_s": 0.2},
        "config": {"driver": "wasatch", "wasatch": {
            "integration_time_s": 0.005, "readings_per_scan": 4, "call_margin_s": 0.5,
            "laser": {"kind": "integrated", "power_mw": 100.0}}},
    }  # fmt: skip
    data = {"deployment": "hung", "robot": f"hung{free_port()}", "workdir": str(REPO),
            "router": {"listen": [endpoint]}, "services": {"probe": probe}}  # fmt: skip
    path = tmp_path / "deployment.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    sup = Supervisor(path, tmp_path / "run")
    try:
        sup.wait_for_line(r"hung_wasatch_probe: the next bulk read hangs", 60)
        sup.wait_for_line(r"\[supervisor\].*probe.*(hung|health)", 20)
        ready = lambda: sum("[supervisor] probe ready" in line for line in list(sup.lines))  # noqa: E731
        assert wait_for(lambda: ready() >= 2, 60.0), "\n".join(sup.lines[-30:])
        assert len(set(sup.pids())) == 2  # restarted once, reading normally since
    finally:
        code = sup.stop()
    assert code == 0, "\n".join(sup.lines[-30:])
