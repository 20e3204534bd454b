"""Test helper, run as ``python -m tests.services.localiser.stuck_localiser ARGS``: the real
localiser service (``python -m services.cli localiser ARGS``), except that in its first start
(``RASPECTLOC_RESTART`` unset or 0) the engine's update hangs on the first scan, as a hung
engine would. Restarted by the supervisor, it runs normally. The hang is patched in from here,
so the service itself carries no test backdoor."""

from __future__ import annotations

import os
import sys
import threading

from raspectloc_common.mcl.filter import MaterialMcl
from services.cli import main


def _hang(self: MaterialMcl, scan: object) -> None:
    print("stuck_localiser: process_scan hangs", file=sys.stderr, flush=True)
    threading.Event().wait()


if __name__ == "__main__":
    if os.environ.get("RASPECTLOC_RESTART", "0") == "0":
        MaterialMcl.process_scan = _hang
    sys.exit(main(["localiser", *sys.argv[1:]]))
