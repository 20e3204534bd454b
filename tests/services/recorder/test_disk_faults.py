"""Recording onto a full or read-only filesystem (issue 7, item 6).

Real filesystems mounted by the test (we are root in CI; each test skips, saying why, where it
cannot mount): a 256 KiB tmpfs that fills up; an ext4 image on a loop device mounted with
``errors=remount-ro`` that the test makes fail mid-run (``/sys/fs/ext4/<dev>/trigger_fs_error``:
the kernel remounts it read-only under the open file, as it does on a real disk error); and a
tmpfs mounted read-only from the start. The recorder must stop with one clear line naming the
file, and what it wrote must stay readable (``iter_messages`` with ``allow_damaged``, and
``recover`` into a complete file).
"""

from __future__ import annotations

import contextlib
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

from raspectloc_common import keys
from raspectloc_common import recording as rec
from services.recorder.service import restart_output
from tests.services.recorder.helpers import client, scan, start, stop, wait_for

pytestmark = pytest.mark.reliability


def _run(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run(list(argv), capture_output=True, text=True)


@contextlib.contextmanager
def _mounted(mount: Path, *argv: str):
    """``mount ARGV MOUNT`` for the duration (skip with the reason if it fails)."""
    mount.mkdir()
    done = _run("mount", *argv, str(mount))
    if done.returncode != 0:
        pytest.skip(f"cannot mount ({' '.join(argv)}): {done.stderr.strip()}")
    try:
        yield mount
    finally:
        _run("umount", str(mount))


def _recorder(net, out: Path, *args: str):
    endpoint, root, hub = net
    proc = start("record", str(out), *args, endpoint=endpoint, root=root)
    if not wait_for(lambda: hub.alive("recorder", timeout=0.2) or proc.poll() is not None, 15):
        stop(proc, signal.SIGKILL)
        raise AssertionError("recorder did not come up")
    return proc


def _publish_until_exit(net, proc, n: int, fault=None, fault_at: int = -1) -> int:
    """Publish up to ``n`` 8.6 KiB scans; call ``fault()`` before scan ``fault_at``."""
    endpoint, root, _ = net
    sent = 0
    with client(endpoint, root) as bus:
        for i in range(n):
            if proc.poll() is not None:
                break
            if i == fault_at:
                fault()
            bus.publish(keys.PROBE_SCAN, scan(i, readings=32, bins=32), block=True)
            sent += 1
            time.sleep(0.005)
        wait_for(lambda: proc.poll() is not None, 10)
    return sent


def _readable(path: Path, tmp_path: Path) -> dict:
    """What survives in ``path``: decoded messages, and a recover() into a complete file."""
    kept = list(rec.iter_messages(path, allow_damaged=True))
    assert kept and all(m.topic == keys.PROBE_SCAN for m in kept)
    seqs = [m.message.header.seq for m in kept]
    assert seqs == list(range(len(seqs))), "lost or reordered messages before the fault"
    fixed = tmp_path / "recovered.mcap"
    state = rec.recover(path, fixed)
    info = rec.read_info(fixed)
    assert info.complete and info.messages == len(kept) == state.messages
    return {"messages_readable": len(kept), "recovered_complete": info.complete,
            "damage": state.damage}  # fmt: skip


def test_full_disk_stops_with_the_file_named_and_all_it_wrote_recoverable(
    net, tmp_path, reliability_figures
):
    with _mounted(tmp_path / "tiny", "-t", "tmpfs", "-o", "size=256k", "tmpfs") as disk:
        out = disk / "full.mcap"
        proc = _recorder(net, out, "--chunk-size", "8192")
        sent = _publish_until_exit(net, proc, 400)
        code, err = stop(proc)
        assert code == 1, err
        assert f"{out}: write failed (No space left on device)" in err
        assert len([line for line in err.splitlines() if "error" in line.lower()]) == 1, err
        figures = _readable(out, tmp_path)
    reliability_figures.update(
        injected="256 KiB tmpfs filled by 8.6 KiB scans", scans_sent=sent, exit_status=code,
        error=err.strip().splitlines()[-1], **figures,
    )  # fmt: skip


def test_disk_turning_read_only_mid_run_stops_with_the_file_named(
    net, tmp_path, reliability_figures
):
    if shutil.which("mkfs.ext4") is None:
        pytest.skip("mkfs.ext4 not installed")
    image = tmp_path / "disk.img"
    with image.open("wb") as f:
        f.truncate(8 * 1024 * 1024)
    made = _run("mkfs.ext4", "-q", "-F", str(image))
    if made.returncode != 0:
        pytest.skip(f"mkfs.ext4 failed: {made.stderr.strip()}")
    loop = _run("losetup", "--find", "--show", str(image))
    if loop.returncode != 0:
        pytest.skip(f"no loop device: {loop.stderr.strip()}")
    dev = loop.stdout.strip()
    try:
        _read_only_mid_run(net, tmp_path, dev, reliability_figures)
    finally:
        _run("losetup", "-d", dev)


def _read_only_mid_run(net, tmp_path: Path, dev: str, reliability_figures: dict) -> None:
    with _mounted(tmp_path / "ext4", "-o", "errors=remount-ro", dev) as disk:
        trigger = Path("/sys/fs/ext4") / Path(dev).name / "trigger_fs_error"
        if not trigger.exists():
            pytest.skip(f"{trigger} missing: cannot make the filesystem fail")
        out = disk / "ro.mcap"
        proc = _recorder(net, out, "--chunk-size", "8192", "--flush-interval", "0.1")
        sent = _publish_until_exit(net, proc, 200, lambda: trigger.write_text("test\n"), 60)
        code, err = stop(proc)
        assert code == 1, err
        # With fsync per chunk (the default) the kernel usually reports the failure at the
        # fsync of the chunk it could not store, before a write sees the read-only remount.
        assert re.search(
            re.escape(f"{out}: ")
            + r"(write failed \(Read-only file system\)|fsync failed \(Input/output error\))",
            err,
        ), err
        assert _run("touch", str(disk / "probe")).returncode != 0, "the disk was not read-only"
        figures = _readable(out, tmp_path)
    assert figures["messages_readable"] >= 30  # the chunks closed before the fault
    reliability_figures.update(
        injected="ext4 (errors=remount-ro) failed after 60 scans: read-only under the open file",
        scans_sent=sent, exit_status=code, error=err.strip().splitlines()[-1], **figures,
    )  # fmt: skip


def test_read_only_filesystem_at_start_is_one_clear_error(net, tmp_path, reliability_figures):
    with _mounted(tmp_path / "ro", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs") as disk:
        out = disk / "never.mcap"
        endpoint, root, _ = net
        proc = start("record", str(out), endpoint=endpoint, root=root)
        assert wait_for(lambda: proc.poll() is not None, 15), "the recorder kept running"
        code, err = stop(proc)
    # RecordingError (exit 2: bad input, which the supervisor does not retry: a restart cannot
    # make the folder writable); one line naming the file and the reason.
    assert code == 2, err
    assert err.strip() == f"raspectloc record: error: {out}: cannot create: Read-only file system"
    reliability_figures.update(injected="tmpfs mounted read-only", exit_status=code,
                               error=err.strip())  # fmt: skip


def test_restart_output_names():
    assert restart_output("run/recording.mcap", 0) == "run/recording.mcap"
    assert restart_output("run/recording.mcap", 2) == "run/recording.restart2.mcap"
    assert restart_output("a.b/rec", 1) == "a.b/rec.restart1"
