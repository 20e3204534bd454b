"""Test helper, run as ``python -m tests.services.probe.hung_wasatch_probe ARGS``: the real probe
service (``python -m services.cli probe ARGS``) with the ``wasatch`` driver over the real
Wasatch.PY code and a USB-level fake WP-785 (``usb_fakes.wasatch``). In its first start
(``RASPECTLOC_RESTART`` unset or 0) the fake's bulk read hangs for good after 20 spectra, as a
wedged USB device would; restarted by the supervisor, it runs normally. The fake is put in
place from here, so the service carries no test backdoor."""

from __future__ import annotations

import os
import sys

import numpy as np

from services.cli import main
from tests.services.probe.usb_fakes.wasatch import FakeWasatch, FakeWasatchBus


class _Patch:
    """The one monkeypatch method FakeWasatchBus.install uses, for a process of its own."""

    def setattr(self, target, name, value, raising=True):
        setattr(target, name, value)


if __name__ == "__main__":
    device = FakeWasatch()
    device.hang_limit_s = 3600.0
    first_start = os.environ.get("RASPECTLOC_RESTART", "0") == "0"
    reads = [0]

    def spectrum(integration_ms, firing):
        reads[0] += 1
        if first_start and reads[0] == 20:
            print("hung_wasatch_probe: the next bulk read hangs", file=sys.stderr, flush=True)
            device.hang_next_read()
        return np.full(device.pixels, 500.0)

    device.spectrum_fn = spectrum
    FakeWasatchBus(device).install(_Patch())
    sys.exit(main(["probe", *sys.argv[1:]]))
