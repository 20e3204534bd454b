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
    "missing world": (GOOD + "scenario:\n  world: no/such/w\n", 12, r"scenario\.world: world folder .* not found"),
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
    "router lease too short": (
        GOOD.replace("  listen: [tcp/127.0.0.1:7447]\n", "  listen: [tcp/127.0.0.1:7447]\n  lease_s: 0.1\n"),
        5,
        r"router\.lease_s: expected a number >= 0\.5, got 0\.1",
    ),
    "router lease not finite": (
        GOOD.replace("  listen: [tcp/127.0.0.1:7447]\n", "  listen: [tcp/127.0.0.1:7447]\n  lease_s: .inf\n"),
        5,
        r"router\.lease_s: expected a finite number",
    ),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_file_names_line_and_key(tmp_path: Path, case: str) -> None:
    assert_refused_at(tmp_path, *BAD[case])


def assert_refused_at(tmp_path: Path, text: str, line: int, message: str) -> None:
    """Loading deployment ``text`` fails with ``message`` at ``FILE:line:``."""
    path = write(tmp_path, text)
    with pytest.raises(ConfigError, match=message) as info:
        load_deployment(path)
    assert str(info.value).startswith(f"{path}:{line}:"), str(info.value)


def test_router_lease_and_reconnect_become_zenoh_settings(tmp_path: Path) -> None:
    text = GOOD.replace(
        "  listen: [tcp/127.0.0.1:7447]\n",
        "  listen: [tcp/127.0.0.1:7447]\n  lease_s: 3\n  reconnect_max_s: 1.5\n",
    )
    dep = load_deployment(write(tmp_path, text))
    assert dep.routers[None].options == {
        "transport/link/tx/lease": 3000,
        "connect/retry": {"period_init_ms": 1000, "period_max_ms": 1500,
                          "period_increase_factor": 2.0},
    }  # fmt: skip
    dep.routers[None].zenoh_config()  # Zenoh takes both
    assert load_deployment(write(tmp_path, GOOD, "plain.yaml")).routers[None].options == {}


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
    (tmp_path / "w").mkdir()
    (tmp_path / "w" / "map.yaml").write_text("image: map.png\n")
    (tmp_path / "r.tum").write_text("")
    text = f"""
    deployment: t
    root: test/dep
    workdir: .
    router: {{listen: tcp/127.0.0.1:7447}}
    scenario: {{map: m, world: w, seed: 7, preset: paper, route: {{tum: r.tum}}}}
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
    world = str((tmp_path / "w").resolve())
    route = {"tum": str((tmp_path / "r.tum").resolve())}
    assert cfg["loc"] == {"seed": 3, "map": mapdir, "preset": "paper"}  # own value wins
    assert cfg["odo"] == {
        "sim": {"map": mapdir, "world": world, "route": route, "preset": "paper", "seed": 7}
    }  # the world goes to the simulators only, never to the localiser
    assert cfg["probe"] == {
        "driver": "sim",
        "sim": {"seed": 1, "map": mapdir, "world": world, "route": route, "preset": "paper"},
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


@pytest.mark.parametrize("name", ["sim.yaml", "split.yaml", "replay.yaml", "ros2.yaml"])
def test_shipped_deployments_validate(
    name: str, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """From any folder: services run there, maps/hotel is the embedded one (the repo's)."""
    monkeypatch.setattr(dep_mod, "installed", lambda kind: True)
    monkeypatch.chdir(tmp_path)
    dep = load_deployment(REPO / "deploy" / name)
    assert dep.workdir == tmp_path
    # A robot's deployment runs until stopped; the simulated ones end with their tour.
    assert sum(s.exit_with for s in dep.services.values()) == (0 if name == "ros2.yaml" else 1)
    for spec in dep.services.values():
        if "map" in spec.config:
            assert Path(spec.config["map"]) == REPO / "maps" / "hotel"


# ---------------------------------------------------------------- security: TLS + access control

SECURE = """
deployment: t
root: test/dep
workdir: .
security:
  certs: certs
  identities: [robot, base, viewer]
  access:
    robot: {publish: [probe/scan, odom], serve: [srv/probe/**]}
    base: {publish: [loc/**], serve: [srv/loc/**]}
    viewer: {call: [srv/loc/status]}
hosts:
  base:
    router: {listen: [tls/0.0.0.0:7451], identity: base}
    services: [loc, view]
  robot:
    router: {listen: [tls/127.0.0.1:7450], connect: [tls/10.0.0.2:7451], identity: robot}
    services: [probe]
services:
  loc: {kind: localiser}
  view: {kind: viewer, identity: viewer}
  probe: {kind: probe}
"""


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    from services.tools.certs_cli import generate

    folder = tmp_path_factory.mktemp("dep") / "certs"
    generate(folder, ["robot", "turtle1", "base", "viewer"])  # turtle1: deploy/secure.yaml
    return folder


def _secure(tmp_path: Path, certs: Path, text: str = SECURE) -> Path:
    (tmp_path / "certs").symlink_to(certs)
    return write(tmp_path, text)


def test_secure_routers_and_clients_get_tls_and_access_control(tmp_path, certs) -> None:
    dep = load_deployment(_secure(tmp_path, certs))
    c = str(certs.resolve())
    tls = dep.routers["robot"].options["transport/link/tls"]
    assert tls["root_ca_certificate"] == f"{c}/ca.pem" and tls["enable_mtls"] is True
    assert tls["listen_certificate"] == tls["connect_certificate"] == f"{c}/robot.pem"
    assert tls["listen_private_key"] == f"{c}/robot-key.pem"
    client = dep.client_bus("base")["options"]["transport/link/tls"]
    assert client["connect_certificate"] == f"{c}/base.pem" and "listen_certificate" not in client
    viewer = dep.client_bus("base", "view")["options"]["transport/link/tls"]
    assert viewer["connect_certificate"] == f"{c}/viewer.pem"  # its own identity
    acl = dep.routers["base"].options["access_control"]
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    policies = {p["subjects"][0]: p["rules"] for p in acl["policies"]}
    assert rules["robot/publish"]["key_exprs"] == ["test/dep/probe/scan", "test/dep/odom"]
    assert rules["robot/publish"]["flows"] == ["ingress"]
    assert rules["read"]["flows"] == ["egress"]
    # '**' matches no '@' chunk: health tokens and the supervisor's notices are named apart.
    assert rules["read"]["key_exprs"] == rules["subscribe"]["key_exprs"] == [
        "test/dep/**", "test/dep/@health/**", "test/dep/@supervisor/**"]  # fmt: skip
    assert set(policies["viewer"]) == {"read", "subscribe", "viewer/call", "viewer/health"}
    assert rules["viewer/health"]["key_exprs"] == ["test/dep/@health/view"]
    # the base router relays its viewer service: the next router sees it as 'base'
    assert {"base/publish", "base/serve", "viewer/call", "viewer/health"} <= set(policies["base"])
    assert "robot/publish" not in policies["base"]
    assert {s["id"]: s["cert_common_names"] for s in acl["subjects"]} == {
        "robot": ["robot"], "base": ["base"], "viewer": ["viewer"],
    }  # fmt: skip
    dep.check_files("robot")


def test_check_files_names_a_missing_key(tmp_path, certs) -> None:
    mine = tmp_path / "mine"
    mine.mkdir()
    for f in certs.iterdir():
        if f.name != "robot-key.pem":
            (mine / f.name).write_bytes(f.read_bytes())
    dep = load_deployment(write(tmp_path, SECURE.replace("certs: certs", "certs: mine")))
    dep.check_files("base")  # the base does not need the robot's key
    with pytest.raises(ConfigError, match=r"security\.identities\.robot\.key: .*robot-key\.pem"):
        dep.check_files("robot")


SECURE_BAD = {
    "missing CA": ("certs: certs", "certs: certs\n  ca: nope.pem", 6, r"security\.ca: .*nope\.pem not found"),
    "missing certificate": (
        "identities: [robot, base, viewer]",
        "identities: {robot: {certificate: x.pem}, base: {}, viewer: {}}",
        6, r"security\.identities\.robot\.certificate: .*x\.pem not found",
    ),
    "tcp endpoint": ("tls/127.0.0.1:7450", "tcp/127.0.0.1:7450", 16, r"hosts\.robot\.router\.listen\[0\]: .*tls/ endpoints only"),
    "tcp connect": ("tls/10.0.0.2:7451", "tcp/10.0.0.2:7451", 16, r"router\.connect\[0\]: .*tls/"),
    "router without identity": (", identity: base}", "}", 13, r"hosts\.base\.router: identity: missing"),
    "unknown router identity": ("identity: base}", "identity: bsae}", 13, r"router\.identity: identity: 'bsae' is not"),
    "unknown access identity": ("    viewer: {call", "    viewr: {call", 10, r"security\.access\.viewr: 'viewr' is not under identities"),
    "unknown right": ("{call: [srv/loc/status]}", "{subscribe: [loc/**]}", 10, r"access\.viewer\.subscribe: unknown key"),
    "bad key expression": ("publish: [loc/**]", "publish: [/loc]", 9, r"access\.base\.publish\[0\]: '/loc' is not a key expression"),
    "unknown service identity": ("identity: viewer}", "identity: nobody}", 20, r"services\.view\.identity: 'nobody' is not"),
    "no identities": ("identities: [robot, base, viewer]", "identities: []", 6, r"security\.identities: no identities"),
    "unknown security key": ("certs: certs", "certs: certs\n  keys: x", 6, r"security\.keys: unknown key"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(SECURE_BAD))
def test_bad_security_names_line_and_field(tmp_path, certs, case) -> None:
    old, new, line, message = SECURE_BAD[case]
    assert old in SECURE
    path = _secure(tmp_path, certs, SECURE.replace(old, new))
    with pytest.raises(ConfigError, match=message) as info:
        load_deployment(path)
    assert str(info.value).startswith(f"{path}:{line}:"), str(info.value)


def test_identity_without_security_is_refused(tmp_path) -> None:
    text = GOOD.replace("    kind: viewer", "    kind: viewer\n    identity: viewer")
    with pytest.raises(ConfigError, match=r":10: services\.b\.identity: needs a 'security:'"):
        load_deployment(write(tmp_path, text))


def test_shipped_secure_deployment_validates(tmp_path, certs, monkeypatch) -> None:
    import yaml

    monkeypatch.setattr(dep_mod, "installed", lambda kind: True)
    data = yaml.safe_load((REPO / "deploy" / "secure.yaml").read_text())
    data["workdir"], data["security"]["certs"] = str(REPO), str(certs)
    dep = load_deployment(write(tmp_path, yaml.safe_dump(data, sort_keys=False)))
    assert dep.hosts == ("base", "robot", "viewer")
    assert dep.security.router_identity == {"base": "base", "robot": "turtle1", "viewer": "viewer"}
    acl = dep.routers["base"].options["access_control"]
    policies = {p["subjects"][0]: p["rules"] for p in acl["policies"]}
    assert set(policies["viewer"]) == {"read", "subscribe", "viewer/call", "viewer/health"}
    for host in dep.hosts:
        dep.check_files(host)
