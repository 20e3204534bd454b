"""Record bus traffic to MCAP (``raspectloc record``; also the ``recorder`` service kind).

Subscribes to key expressions under the root (default '**': every data key; '@health' tokens
are never matched) and writes every valid payload, byte for byte, to zstd-chunked MCAP with one
channel per key. Stop with Ctrl-C (SIGINT) or SIGTERM: the file is then finished cleanly. A
killed recorder loses at most the open chunk (see 'raspectloc info --recover'); so does a power
cut, as every closed chunk is fsynced (--fsync chunk, the default; docs/durability.md).

Examples:
  raspectloc record run.mcap --connect tcp/127.0.0.1:7447 --root rsl/turtle1
  raspectloc record run.mcap --exclude '^loc/particles$' --split-duration 300 --map maps/hotel
  raspectloc recorder --config recorder.yaml --name recorder      (as the supervisor runs it)
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from typing import Any

from raspectloc_common.config import from_mapping
from services._service_cli import add_bus_arguments, load_service_config, stop_on_signals
from services.recorder.service import RecorderParams, run_recorder

# command-line flag -> RecorderParams field (flags left unset keep the config file's values)
_FLAGS = {
    "keys": "keys",
    "exclude": "exclude",
    "split_size": "split_size",
    "split_duration": "split_duration_s",
    "chunk_size": "chunk_size",
    "flush_interval": "flush_interval_s",
    "fsync": "fsync",
    "fsync_interval": "fsync_interval_s",
    "map": "map",
    "deployment": "deployment",
    "duration": "duration_s",
    "overwrite": "overwrite",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("output", nargs="?", help="output file OUT.mcap")
    add_bus_arguments(parser, "recorder", config_required=False)
    parser.add_argument("--keys", nargs="+", metavar="EXPR", help="key expressions (default **)")
    parser.add_argument("--exclude", metavar="REGEX", help="do not record keys matching REGEX")
    split = parser.add_mutually_exclusive_group()
    split.add_argument("--split-size", type=int, metavar="BYTES", help="roll files at BYTES")
    split.add_argument("--split-duration", type=float, metavar="S", help="roll files every S s")
    parser.add_argument("--chunk-size", type=int, metavar="BYTES", help="chunk size (1 MiB)")
    parser.add_argument("--flush-interval", type=float, metavar="S", help="max chunk age (1 s)")
    parser.add_argument(
        "--fsync", choices=("chunk", "interval", "none"),
        help="force closed chunks to the disk after each chunk (default), every --fsync-interval,"
        " or never",
    )  # fmt: skip
    parser.add_argument(
        "--fsync-interval", type=float, metavar="S", help="least time between fsyncs (1 s)"
    )
    parser.add_argument("--map", metavar="DIR", help="attach this material map folder")
    parser.add_argument("--deployment", metavar="FILE", help="attach this deployment file")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    parser.add_argument("--overwrite", action="store_true", default=None, help="replace files")


def validate_config(section: Mapping[str, Any]) -> None:
    """Check a deployment's ``recorder`` section early (the supervisor calls this)."""
    from_mapping(RecorderParams, section, "recorder")


def build_params(args: argparse.Namespace, body: dict[str, Any]) -> RecorderParams:
    body = dict(body)
    if args.output:
        body["output"] = args.output
    for flag, name in _FLAGS.items():
        value = getattr(args, flag)
        if value is not None:
            body[name] = value
    return from_mapping(RecorderParams, body, f"{args.config or 'command line'}: recorder")


def run(args: argparse.Namespace) -> int:
    bus, body = load_service_config(args, "recorder")
    params = build_params(args, body)
    return run_recorder(params, bus, args.name or "recorder", stop_on_signals())
