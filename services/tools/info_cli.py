"""Summarise an MCAP recording: duration, per-key counts, rates and sizes, attachments, and
whether the file is complete; rewrite a truncated or damaged one as a clean file.

Every chunk is read and CRC-checked, so the answer also says whether the file is intact. A
file without footer (a killed recorder, a full disk) is reported as incomplete with the number
of messages recovered; exit status 0 for a complete file, 1 for an incomplete or damaged one.

``--check`` also decodes every message as the readers do (``recording.iter_messages``) and
lists those that do not decode (topic, log time, reason) with a summary line, and the body
fields it ignored because this build does not know them; exit status 1 as soon as one message
does not decode (or the file is incomplete). With ``--json`` the same goes under ``check``.

Examples:
  raspectloc info run.mcap
  raspectloc info run.mcap --json
  raspectloc info run.mcap --check
  raspectloc info crashed.mcap --recover clean.mcap
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys

from raspectloc_common import codec
from raspectloc_common.recording import SkippedMessages, iter_messages, read_info, recover


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", help="recording IN.mcap")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.add_argument(
        "--recover", metavar="OUT", help="write every readable message to a clean file OUT"
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="decode every message; list those that do not decode (exit status 1 if any)",
    )


def _time(ns: int) -> str:
    stamp = dt.datetime.fromtimestamp(ns * 1e-9, dt.UTC)
    return f"{stamp.isoformat(timespec='milliseconds')} ({ns} ns)"


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return ""


def print_table(info: dict) -> None:
    status = "complete" if info["complete"] else f"INCOMPLETE: {info['damage']}"
    print(f"file:        {info['path']} ({_size(info['size_bytes'])})")
    print(f"status:      {status}")
    print(f"messages:    {info['messages']}" + ("" if info["complete"] else " (recovered)"))
    if info["messages"]:
        print(f"start:       {_time(info['start_ns'])}")
        print(f"end:         {_time(info['end_ns'])}")
    print(f"duration:    {info['duration_s']:.3f} s")
    width = max([len(t["topic"]) for t in info["topics"]] + [5])
    print(
        f"\n{'key':<{width}}  {'count':>8}  {'rate Hz':>9}  {'mean size':>10}  {'total':>10}  type"
    )
    for t in info["topics"]:
        kind = t["encoding"].rpartition("raspectloc.")[2] or t["encoding"]
        print(
            f"{t['topic']:<{width}}  {t['count']:>8}  {t['rate_hz']:>9.2f}  "
            f"{_size(t['mean_bytes']):>10}  {_size(t['payload_bytes']):>10}  {kind}"
        )
    if info["attachments"]:
        print("\nattachments:")
        for a in info["attachments"]:
            print(f"  {a['name']}  {a['media_type']}  {_size(a['size_bytes'])}")
    for name, data in info["metadata"].items():
        print(f"\nmetadata {name}: " + ", ".join(f"{k}={v}" for k, v in data.items()))


def check(path: str) -> dict:
    """Decode every message of ``path``: what ``--check`` reports (``SkippedMessages.to_dict``
    plus ``unknown_fields``: [{type, field, count}] of the body fields ignored)."""
    skipped = SkippedMessages()
    before = codec.unknown_field_counts()
    for _ in iter_messages(path, allow_damaged=True, skipped=skipped):
        pass
    after = codec.unknown_field_counts()
    out = skipped.to_dict()
    out["summary"] = skipped.summary()
    out["unknown_fields"] = [
        {"type": t, "field": f, "count": n - before.get((t, f), 0)}
        for (t, f), n in sorted(after.items())
        if n > before.get((t, f), 0)
    ]
    return out


def print_check(result: dict) -> None:
    if result["messages"]:
        width = max(len(x["topic"]) for x in result["messages"])
        print(f"\nundecodable messages:\n{'key':<{width}}  {'log time':<42}  reason")
        for x in result["messages"]:
            print(f"{x['topic']:<{width}}  {_time(x['log_time_ns']):<42}  {x['detail']}")
        if not result["listed_all"]:
            print(f"... and {result['undecodable'] - len(result['messages'])} more (not listed)")
    for u in result["unknown_fields"]:
        print(f"ignored unknown field {u['type']}.{u['field']} in {u['count']} messages")
    print(f"\ncheck: {result['summary']}")


def run(args: argparse.Namespace) -> int:
    info = read_info(args.input)
    data = info.to_dict()
    result = check(args.input) if args.check else None
    if result is not None:
        data["check"] = result
    if args.json:
        json.dump(data, sys.stdout, indent=2)
        print()
    else:
        print_table(data)
        if result is not None:
            print_check(result)
    if args.recover:
        state = recover(args.input, args.recover)
        print(
            f"recovered {state.messages} messages into {args.recover}"
            + (f" (source: {state.damage})" if state.damage else ""),
            file=sys.stderr,
        )
    return 0 if info.complete and not (result and result["undecodable"]) else 1
