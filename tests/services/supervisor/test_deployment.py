"""Deployment files: every validation error names the file, the line and the key path."""

from __future__ import annotations

import textwrap
import types
from pathlib import Path

import pytest

from raspectloc_common.errors import ConfigError
from services.supervisor import deployment as dep_mod
from services.supervisor.deployment import load_deployment

REPO = Path(__file__).resolve().parents[3]
FAKE = '["{python}", -m, tests.services.supervisor.fake_service]'


@pytest.fixture(autouse=True)
def _all_kinds_installed(monkeypatch: pytest.MonkeyPatch) -> None:
    # The services land in parallel; the schema checks must not depend on which are present.
    monkeypatch.setattr(dep_mod, "installed", lambda kind: kind != "recorder")


def write(tmp_path: Path, text: str, name: str = "d.yaml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text).lstrip("\n"))
    return path


GOOD = """
deployment: t
root: test/dep
router:
  listen: [tcp/127.0.0.1:7447]
services:
  a:
    kind: localiser
  b:
    kind: viewer
    after: [a]
"""


def test_good_file_orders_dependencies_and_gives_client_bus(tmp_path: Path) -> None:
    text = GOOD.replace("  a:\n    kind: localiser\n", "") + "  a:\n    kind: localiser\n"
    dep = load_deployment(write(tmp_path, text))  # b comes first in the file but needs a
    assert list(dep.services) == ["a", "b"]
    assert dep.root == "test/dep"
    assert dep.client_bus(None) == {
        "mode": "client",
        "connect": ["tcp/127.0.0.1:7447"],
        "root": "test/dep",
    }
    assert dep.services["b"].restart.policy == "on-failure"


# (file text, expected line, expected text in the message)
BAD = {
    "unknown top key": (GOOD + "colour: blue\n", 11, r"colour: unknown key"),
    "unknown service key": (
        GOOD.replace("    after: [a]", "    after: [a]\n    restarts: 3"),
        11,
        r"services\.b\.restarts: unknown key",
    ),
    "missing after": (GOOD.replace("after: [a]", "after: [a, c]"), 10, r"after\[1\]: no service named 'c'"),
    "unknown kind": (GOOD.replace("kind: viewer", "kind: viewr"), 9, r"services\.b\.kind: unknown kind 'viewr'"),
    "cycle": (GOOD.replace("    kind: localiser", "    kind: localiser\n    after: [b]"), 8, r"dependency cycle: a -> b -> a"),
    "bad port": (GOOD.replace("7447", "99999"), 4, r"router\.listen\[0\]: .*port"),
    "bad endpoint": (GOOD.replace("tcp/127.0.0.1:7447", "127.0.0.1:7447"), 4, r"router\.listen\[0\]: .*not an endpoint"),
    "port 0": (GOOD.replace("7447", "0"), 4, r"port 0"),
    "bad root": (GOOD.replace("test/dep", "test/*"), 2, r"root: .*invalid chunk"),
    "missing map": (GOOD + "scenario:\n  map: no/such/map\n", 12, r"scenario\.map: map folder .* not found"),
    "missing route": (
        GOOD + "scenario:\n  route: {tum: nope.tum}\n",
        12,
        r"scenario\.route\.tum: route file",
    ),
    "bad scenario key": (GOOD + "scenario:\n  speed: 2\n", 12, r"scenario\.speed: unknown key"),
    "duplicate key": (GOOD + "  a:\n    kind: probe\n", 11, r"services\.a: duplicate key"),
    "bad policy": (GOOD + "    restart: {policy: sometimes}\n", 11, r"restart\.policy: 'sometimes'"),
    "negative limit": (GOOD + "    restart: {limit: -1}\n", 11, r"restart\.limit: expected an integer >= 0"),
    "exit_with always": (
        GOOD + "    exit_with: true\n    restart: {policy: always}\n",
        11,
        r"cannot use policy 'always'",
    ),
    "config not mapping": (GOOD + "    config: [1, 2]\n", 11, r"services\.b\.config: expected a mapping"),
    "not installed": (GOOD.replace("kind: viewer", "kind: recorder"), 9, r"'raspectloc recorder' is not installed"),
    "no services": (GOOD.split("services:")[0] + "services: {}\n", 5, r"no services"),
    "missing router": (GOOD.replace("router:\n  listen: [tcp/127.0.0.1:7447]\n", ""), 1, r"missing required key 'router'"),
    "bad service name": (GOOD.replace("  b:", "  b/c:"), 8, r"not a valid key chunk"),
    "bad yaml": (GOOD + "  c: [\n", 12, r"invalid YAML"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_file_names_line_and_key(tmp_path: Path, case: str) -> None:
    text, line, message = BAD[case]
    path = write(tmp_path, text)
    with pytest.raises(ConfigError, match=message) as info:
        load_deployment(path)
    assert str(info.value).startswith(f"{path}:{line}:"), str(info.value)


def test_missing_file_is_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_deployment(tmp_path / "nope.yaml")


def test_optional_service_not_installed_is_skipped(tmp_path: Path) -> None:
    text = (
        GOOD
        + "  rec:\n    kind: recorder\n    optional: true\n  c:\n    kind: probe\n    after: [rec]\n"
    )
    dep = load_deployment(write(tmp_path, text))
    assert dep.skipped == ("rec",)
    assert list(dep.services) == ["a", "b", "c"]


def test_scenario_values_go_to_the_kinds_listed(tmp_path: Path) -> None:
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "map.yaml").write_text("image: map.png\n")
    (tmp_path / "r.tum").write_text("")
    text = f"""
    deployment: t
    root: test/dep
    workdir: .
    router: {{listen: tcp/127.0.0.1:7447}}
    scenario: {{map: m, seed: 7, preset: paper, route: {{tum: r.tum}}}}
    services:
      loc: {{kind: localiser, config: {{seed: 3}}}}
      odo: {{kind: odometry}}
      tum: {{kind: odometry, config: {{source: tum, tum: {{file: x.tum}}}}}}
      probe: {{kind: probe, config: {{driver: sim, sim: {{seed: 1}}}}}}
      rep: {{kind: replay}}
      view: {{kind: viewer, shared: []}}
      fake: {{command: {FAKE}}}
    """
    dep = load_deployment(write(tmp_path, text))
    cfg = {n: dict(s.config) for n, s in dep.services.items()}
    mapdir = str((tmp_path / "m").resolve())
    route = {"tum": str((tmp_path / "r.tum").resolve())}
    assert cfg["loc"] == {"seed": 3, "map": mapdir, "preset": "paper"}  # own value wins
    assert cfg["odo"] == {"sim": {"map": mapdir, "route": route, "preset": "paper", "seed": 7}}
    assert cfg["probe"] == {
        "driver": "sim",
        "sim": {"seed": 1, "map": mapdir, "route": route, "preset": "paper"},
    }
    assert cfg["tum"] == {"source": "tum", "tum": {"file": "x.tum"}}  # not simulated: nothing
    assert cfg["rep"] == {} and cfg["view"] == {} and cfg["fake"] == {}
    assert dep.services["fake"].kind == "service"


def test_service_validate_config_hook_names_the_line(tmp_path: Path, monkeypatch) -> None:
    def validate_config(section):
        if "bogus" in section:
            raise ConfigError("replay: unknown key 'bogus'")

    module = types.SimpleNamespace(validate_config=validate_config)
    monkeypatch.setattr(dep_mod.importlib, "import_module", lambda name: module)
    text = GOOD + "  r:\n    kind: replay\n    config:\n      bogus: 1\n"
    with pytest.raises(ConfigError, match=r":13: services\.r\.config: replay: unknown key 'bogus'"):
        load_deployment(write(tmp_path, text))
    assert "r" in load_deployment(write(tmp_path, GOOD + "  r:\n    kind: replay\n")).services


def test_hosts_assign_each_service_once(tmp_path: Path) -> None:
    text = """
    deployment: t
    root: test/dep
    hosts:
      robot:
        router: {listen: [tcp/0.0.0.0:7450], connect: [tcp/10.0.0.2:7451]}
        services: [a]
      base:
        router: {listen: [tcp/0.0.0.0:7451]}
        services: [b]
    services:
      a: {kind: probe, after: [b]}
      b: {kind: localiser}
    """
    dep = load_deployment(write(tmp_path, text))
    assert dep.hosts == ("robot", "base")
    assert [s.name for s in dep.on_host("robot")] == ["a"]
    assert dep.client_bus("robot")["connect"] == ["tcp/127.0.0.1:7450"]
    assert dep.routers["robot"].connect == ("tcp/10.0.0.2:7451",)
    unassigned = text.replace("services: [b]", "services: []")
    with pytest.raises(ConfigError, match=r":12: services\.b: not assigned to any host"):
        load_deployment(write(tmp_path, unassigned, "u.yaml"))
    twice = text.replace("services: [b]", "services: [b, a]")
    with pytest.raises(ConfigError, match=r":9: hosts\.base\.services\[1\]: 'a' is already on"):
        load_deployment(write(tmp_path, twice, "t.yaml"))


@pytest.mark.parametrize("name", ["sim.yaml", "split.yaml", "replay.yaml"])
def test_shipped_deployments_validate(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(dep_mod, "installed", lambda kind: True)
    dep = load_deployment(REPO / "deploy" / name)
    assert dep.workdir == REPO
    assert sum(s.exit_with for s in dep.services.values()) == 1
    for spec in dep.services.values():
        if "map" in spec.config:
            assert Path(spec.config["map"]) == REPO / "maps" / "hotel"
