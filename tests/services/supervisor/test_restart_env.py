"""What the supervisor gives each (re)started child: RASPECTLOC_RESTART and a short lease."""

from __future__ import annotations

import subprocess
import sys
import uuid
from pathlib import Path

import yaml

from services.supervisor.local import free_port
from services.supervisor.runner import CHILD_LEASE_MS

REPO = Path(__file__).resolve().parents[3]
# Appends RASPECTLOC_RESTART and the bus options of its config file, then crashes (exit 3).
CRASHER = (
    "import os, sys, yaml; cfg = yaml.safe_load(open(sys.argv[sys.argv.index('--config') + 1]));"
    "open(os.environ['RASPECTLOC_RUN_DIR'] + '/seen', 'a').write("
    "os.environ['RASPECTLOC_RESTART'] + ' ' + repr(cfg['bus']['options']) + '\\n'); sys.exit(3)"
)


def test_children_get_their_restart_count_and_lease_until_given_up(tmp_path: Path) -> None:
    deployment = {
        "deployment": "env",
        "root": f"test/{uuid.uuid4().hex[:12]}",
        "workdir": str(REPO),
        "router": {"listen": [f"tcp/127.0.0.1:{free_port()}"]},
        "services": {
            "crasher": {
                "kind": "viewer",
                "command": ["{python}", "-c", CRASHER],
                "restart": {"limit": 2, "backoff_s": 0.05},
            }
        },
    }
    path = tmp_path / "d.yaml"
    path.write_text(yaml.safe_dump(deployment))
    run = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, "-m", "services.cli", "up", str(path), "--log-dir", str(run)],
        cwd=REPO, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 1, done.stdout + done.stderr
    lease = repr({"transport/link/tx/lease": CHILD_LEASE_MS})
    assert (run / "seen").read_text().splitlines() == [f"{n} {lease}" for n in range(3)]
    assert "crasher ended: exit 3; gave up after 2 restart(s) (limit 2)" in done.stdout
