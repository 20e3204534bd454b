import argparse

import pytest

from services import cli as top
from services.bench import cli


def test_bench_lists_its_benchmarks(capsys):
    with pytest.raises(SystemExit):
        top.main(["bench", "--help"])
    out = capsys.readouterr().out
    assert "accuracy" in out and "global" in out and "speed" in out


def test_bench_needs_a_benchmark(capsys):
    with pytest.raises(SystemExit) as exit_:
        top.main(["bench"])
    assert exit_.value.code == 2
    assert "BENCHMARK" in capsys.readouterr().err


def test_every_benchmark_has_its_subcommand():
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    for name in ("accuracy", "global", "speed"):
        with pytest.raises(SystemExit) as exit_:
            parser.parse_args([name, "--help"])
        assert exit_.value.code == 0
