import argparse

import pytest

from services import cli as top
from services.bench import cli


def test_bench_lists_its_benchmarks(capsys):
    with pytest.raises(SystemExit):
        top.main(["bench", "--help"])
    out = capsys.readouterr().out
    assert "accuracy" in out and "speed" in out


def test_bench_needs_a_benchmark(capsys):
    with pytest.raises(SystemExit) as exit_:
        top.main(["bench"])
    assert exit_.value.code == 2
    assert "BENCHMARK" in capsys.readouterr().err


def test_a_missing_module_is_left_out_but_a_broken_one_fails(monkeypatch):
    monkeypatch.setitem(cli.BENCHMARKS, "absent", ("services.bench.no_such_module", "x"))
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    with pytest.raises(SystemExit):
        parser.parse_args(["absent"])
    monkeypatch.setitem(cli.BENCHMARKS, "broken", ("services.bench.broken_bench", "x"))

    def fail(name, *args, **kwargs):
        if name == "services.bench.broken_bench":
            raise ModuleNotFoundError("No module named 'nowhere'", name="nowhere")
        return real(name, *args, **kwargs)

    real = cli.importlib.import_module
    monkeypatch.setattr(cli.importlib, "import_module", fail)
    with pytest.raises(ModuleNotFoundError, match="nowhere"):
        cli.add_arguments(argparse.ArgumentParser())
