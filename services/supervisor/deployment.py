"""Deployment files: schema, validation (naming file, line and key path) and the run plan.

A deployment (``deploy/*.yaml``) says which services run, in which order, on which host, with
which configuration, and how the supervisor restarts them. ``load_deployment`` checks the whole
file before anything starts; every problem is a ``ConfigError`` ``FILE:LINE: key.path: what``.
The schema is documented in ``deploy/README.md``; the shared ``scenario:`` values are merged
into the services as ``SCENARIO_TARGETS`` says (a service's own value wins). An optional
``security:`` section (deploy/secure.yaml) turns on mutual TLS on every link and Zenoh access
control in every router: see ``Security``.
"""

from __future__ import annotations

import importlib
import importlib.util
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from raspectloc_common import embedded, keys
from raspectloc_common.bus import BusConfig
from raspectloc_common.errors import ConfigError
from services.supervisor._located import KeyPath, Located, load_located
from services.supervisor.security import ACCESS_FIELDS, Access, Security, TlsIdentity

KINDS = ("probe", "odometry", "localiser", "viewer", "recorder", "replay")
"""Service kinds: each runs as ``raspectloc <kind> --config FILE --name NAME``."""

SCENARIO_KEYS = ("map", "world", "route", "preset", "seed")
"""Keys of the shared ``scenario:`` section."""

SCENARIO_TARGETS: Mapping[str, tuple[tuple[str, ...], str | None]] = {
    "odometry": (("map", "world", "route", "preset", "seed"), "source"),
    "probe": (("map", "world", "route", "preset", "seed"), "driver"),
    "localiser": (("map", "preset", "seed"), None),
    "viewer": (("map",), None),
    "recorder": (("map",), None),
}
"""Kind -> (scenario keys it takes, selector). Without a selector the keys go to the top of the
service's config section; with one (odometry ``source``, probe ``driver``) they go into the
``sim:`` sub-section, and only when the selector is ``sim`` (its default). A value the service
sets itself wins; ``shared: [keys]`` on a service replaces the list (``[]``: take none)."""

PATH_KEYS = ("map", "world", "route")
"""Config keys holding paths: checked to exist (relative to ``workdir``, else the embedded
entry they name, e.g. ``maps/hotel``) and made absolute before starting."""

_TOP = {
    "deployment", "root", "robot", "workdir", "router", "hosts", "scenario", "services", "security",
}  # fmt: skip
_ROUTER = {"listen", "connect", "identity", "lease_s", "reconnect_max_s"}
_HOST = {"router", "services"}
_SERVICE = {
    "kind", "config", "after", "restart", "exit_with", "health_timeout_s", "stop_timeout_s",
    "command", "optional", "shared", "identity", "on_dependency_restart", "stop_after", "robot",
}  # fmt: skip
_RESTART = {"policy", "burst", "limit", "interval_s", "backoff_s", "backoff_max_s", "reset_after_s"}

ON_DEPENDENCY_RESTART = ("ignore", "notify", "restart")
"""What a service does when one of its ``after`` dependencies (on its host) is restarted."""

STOP_RANK: Mapping[str, int] = {
    "probe": 0, "odometry": 0, "replay": 0, "localiser": 1, "viewer": 2, "recorder": 3,
}  # fmt: skip
"""Stop stage of each kind: sources first, then the localiser, then the viewer, the recorder
last (after the others have exited, so it records what they published). A service with only a
``command`` (no kind) is stage 1. ``stop_after`` moves a service to a later stage."""


@dataclass(frozen=True)
class RestartSpec:
    """When and how often the supervisor restarts a service that ended."""

    policy: Literal["on-failure", "always", "never"] = "on-failure"
    """on-failure: restart after a non-zero exit or a lost health token; always: also after 0."""
    burst: int = 3
    """Restarts allowed within ``interval_s`` (systemd's StartLimitBurst; YAML ``burst`` or its
    older name ``limit``); one more failure in that window gives up on the deployment."""
    interval_s: float = math.inf
    """Window the restarts are counted in [s] (systemd's StartLimitIntervalSec); inf = the
    whole run (what ``limit`` alone always meant)."""
    backoff_s: float = 0.5
    """Wait before the first restart [s]; doubled for each further restart."""
    backoff_max_s: float = 10.0
    """Longest wait between restarts [s]."""
    reset_after_s: float = 60.0
    """After this long healthy (ready) the next failure waits ``backoff_s`` again [s]."""

    @property
    def limit(self) -> int:
        """The older name of ``burst``."""
        return self.burst


@dataclass(frozen=True)
class ServiceSpec:
    """One service of a deployment, validated."""

    name: str
    kind: str
    config: Mapping[str, Any]
    """The service's config section (scenario values merged in, paths made absolute)."""
    after: tuple[str, ...] = ()
    restart: RestartSpec = field(default_factory=RestartSpec)
    exit_with: bool = False
    health_timeout_s: float = 30.0
    stop_timeout_s: float = 5.0
    command: tuple[str, ...] | None = None
    """Command replacing ``python -m services.cli <kind>`` ('{python}' = this interpreter)."""
    host: str | None = None
    optional: bool = False
    identity: str | None = None
    """TLS identity it connects with (secure deployments; default: its host router's)."""
    on_dependency_restart: Literal["ignore", "notify", "restart"] = "ignore"
    """When a service of its ``after`` list (on its host) is restarted: ignore; notify (a log
    line and a message on ``<root>/@supervisor/<name>`` once the dependency is ready again);
    restart (stopped at once, started again once the dependency is ready, not counted as a
    failure of its own)."""
    stop_after: tuple[str, ...] = ()
    """Services (on its host) that must have exited before it is stopped (besides STOP_RANK)."""
    root: str | None = None
    """Its own key root ``rsl/<robot>`` (``robot:`` on the service; a fleet's services of
    several robots behind one router, docs/fleet.md); None = the deployment's root."""


@dataclass(frozen=True)
class Deployment:
    """A validated deployment; ``services`` in start (dependency) order."""

    name: str
    path: Path
    root: str
    workdir: Path
    routers: Mapping[str | None, BusConfig]
    """Router session per host (key None when the file has no ``hosts:``)."""
    services: Mapping[str, ServiceSpec]
    skipped: tuple[str, ...] = ()
    """Optional services left out because their kind is not installed."""
    security: Security | None = None
    """TLS identities and access rules (``security:``); None = plain TCP, no access control."""

    @property
    def hosts(self) -> tuple[str, ...]:
        return tuple(h for h in self.routers if h is not None)

    @property
    def roots(self) -> tuple[str, ...]:
        """Every key root in use: the deployment's, then the services' own (``robot:``)."""
        own = [s.root for s in self.services.values() if s.root]
        return tuple(dict.fromkeys([self.root, *own]))

    def on_host(self, host: str | None) -> list[ServiceSpec]:
        """Services this host's supervisor starts, in start order."""
        return [s for s in self.services.values() if host is None or s.host == host]

    def stop_stages(self, host: str | None) -> list[list[ServiceSpec]]:
        """This host's services in stop order: stage by stage (see ``stop_stage_of``)."""
        stage = stop_stage_of(self.services)
        specs = self.on_host(host)
        return [
            [s for s in specs if stage[s.name] == n] for n in sorted({stage[s.name] for s in specs})
        ]

    def client_bus(self, host: str | None, service: str | None = None) -> dict[str, Any]:
        """The ``bus:`` section a service on ``host`` gets: client of that host's router.

        In a secure deployment it also holds the TLS settings of the service's identity
        (``service`` given and with its own ``identity:``) or else of the host router's.
        """
        router = self.routers[host]
        spec = self.services.get(service) if service is not None else None
        bus: dict[str, Any] = {
            "mode": "client",
            "connect": [_client_endpoint(router.listen[0])],
            "root": (spec.root if spec is not None else None) or self.root,
        }
        if self.security is not None:
            identity = (spec.identity if spec else None) or self.security.router_identity[host]
            bus["options"] = {"transport/link/tls": self.security.tls(identity, router=False)}
        return bus

    def check_files(self, host: str | None) -> None:
        """Raise ConfigError naming the file and field if a TLS file ``host`` needs is missing.

        Run on the host before starting it: other hosts' keys need not (and should not) be
        present, so load_deployment checks only the CA and the certificates.
        """
        if self.security is None:
            return
        used = {self.security.router_identity[host]}
        used |= {s.identity for s in self.on_host(host) if s.identity}
        for name in sorted(used):
            ident = self.security.identities[name]
            if not ident.key.is_file():
                raise ConfigError(
                    f"{self.path}: security.identities.{name}.key: {ident.key} not found "
                    f"(host {host or '(this one)'} needs it; make it with raspectloc certs)"
                )


def stop_stage_of(services: Mapping[str, ServiceSpec]) -> dict[str, int]:
    """Service name -> stop stage: the kind's ``STOP_RANK`` (1 for a command-only service),
    later than every service of its ``stop_after`` on the same host. Stages stop one after
    the other. ``ValueError`` naming the services on a ``stop_after`` cycle."""
    stage: dict[str, int] = {}
    visiting: list[str] = []

    def visit(name: str) -> int:
        if name in stage:
            return stage[name]
        if name in visiting:
            raise ValueError(" -> ".join([*visiting[visiting.index(name) :], name]))
        visiting.append(name)
        spec = services[name]
        deps = [d for d in spec.stop_after if d in services and services[d].host == spec.host]
        stage[name] = max([STOP_RANK.get(spec.kind, 1), *(visit(d) + 1 for d in deps)])
        visiting.pop()
        return stage[name]

    for name in services:
        visit(name)
    return stage


def _client_endpoint(listen: str) -> str:
    """Where a local client reaches a router listening on ``listen`` (any-address -> loopback)."""
    proto, _, rest = listen.partition("/")
    rest = rest.replace("0.0.0.0:", "127.0.0.1:", 1).replace("[::]:", "[::1]:", 1)
    return f"{proto}/{rest}"


def installed(kind: str) -> bool:
    """True if ``raspectloc <kind>`` exists (registered in COMMANDS and its module present)."""
    from services.cli import COMMANDS

    if kind not in COMMANDS:
        return False
    try:
        return importlib.util.find_spec(COMMANDS[kind][0]) is not None
    except ImportError:
        return False


def load_deployment(path: str | Path) -> Deployment:
    """Read and validate the deployment file ``path`` (see the module docstring)."""
    return _Validator(load_located(path)).deployment()


class _Validator:
    def __init__(self, doc: Located) -> None:
        self.doc = doc

    def err(self, at: KeyPath, message: str) -> ConfigError:
        return self.doc.error(at, message)

    def mapping(self, at: KeyPath, value: Any, allowed: set[str] | None) -> dict[str, Any]:
        if value is None:
            value = {}
        if not isinstance(value, Mapping):
            raise self.err(at, f"expected a mapping, got {type(value).__name__}")
        for key in value:
            if not isinstance(key, str):
                raise self.err(at, f"keys must be strings, got {key!r}")
            if allowed is not None and key not in allowed:
                raise self.err(at + (key,), f"unknown key (known: {', '.join(sorted(allowed))})")
        return dict(value)

    def str_list(self, at: KeyPath, value: Any) -> tuple[str, ...]:
        if value is None:
            return ()
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise self.err(at, f"expected a list of strings, got {value!r}")
        return tuple(value)

    def number(self, at: KeyPath, value: Any, low: float, integer: bool = False) -> float:
        ok = isinstance(value, int) if integer else isinstance(value, int | float)
        if isinstance(value, bool) or not ok or value < low:
            what = "an integer" if integer else "a number"
            raise self.err(at, f"expected {what} >= {low:g}, got {value!r}")
        return value

    def millis(self, at: KeyPath, value: Any, low: float) -> int:
        """A finite number of seconds >= ``low`` as whole milliseconds (for Zenoh settings)."""
        seconds = self.number(at, value, low)
        if not math.isfinite(seconds):
            raise self.err(at, f"expected a finite number, got {seconds!r}")
        return round(seconds * 1000)

    def chunk(self, at: KeyPath, value: Any, what: str) -> str:
        try:
            return keys.validate_chunk(value, what)
        except ConfigError as e:
            raise self.err(at, str(e)) from None

    # ------------------------------------------------------------------ top level

    def deployment(self) -> Deployment:
        top = self.mapping((), self.doc.data, _TOP)
        for required in ("deployment", "services"):
            if required not in top:
                raise self.err((), f"missing required key {required!r}")
        name = self.chunk(("deployment",), top["deployment"], "deployment")
        root = self.root(top)
        workdir = self.workdir(top.get("workdir"))
        scenario = self.scenario(top.get("scenario"), workdir)
        raw = self.mapping(("services",), top["services"], None)
        if not raw:
            raise self.err(("services",), "no services given")
        services, skipped = {}, []
        for sname, body in raw.items():
            spec = self.service(sname, body, scenario, workdir)
            if spec.optional and not installed(spec.kind) and spec.command is None:
                skipped.append(sname)
            else:
                services[sname] = spec
        routers, host_of = self.routers(top, set(raw))
        services = {n: _with_host(s, host_of.get(n)) for n, s in services.items()}
        order = self.order(services, set(skipped))
        security = self.security(top, workdir, services)
        if security is not None:
            routers, security = self.secure_routers(top, routers, security, root, services)
        return Deployment(
            name, self.doc.path, root, workdir, routers, {n: services[n] for n in order},
            tuple(skipped), security,
        )  # fmt: skip

    def root(self, top: Mapping[str, Any]) -> str:
        if "root" in top and "robot" in top:
            raise self.err(("robot",), "give either 'root' or 'robot', not both")
        try:
            if "root" in top:
                return keys.validate_root(top["root"])
            return keys.root_for(top.get("robot", keys.DEFAULT_ROBOT))
        except ConfigError as e:
            raise self.err(("root",) if "root" in top else ("robot",), str(e)) from None

    def workdir(self, value: Any) -> Path:
        if value is None:
            return Path.cwd()
        if not isinstance(value, str):
            raise self.err(("workdir",), f"expected a path, got {value!r}")
        folder = (self.doc.path.parent / value).resolve()
        if not folder.is_dir():
            raise self.err(("workdir",), f"{folder} is not a folder")
        return folder

    def scenario(self, value: Any, workdir: Path) -> dict[str, Any]:
        scenario = self.mapping(("scenario",), value, set(SCENARIO_KEYS))
        return {k: self.path_value(("scenario", k), k, v, workdir) for k, v in scenario.items()}

    def path_value(self, at: KeyPath, key: str, value: Any, workdir: Path) -> Any:
        """Check and absolutise a ``map`` folder or ``route`` file; other values unchanged.

        ``route`` may be a RouteParams mapping (``raspectloc_common.sim.route``): its ``tum``
        file is checked; waypoints pass unchanged.
        """
        if key == "route" and isinstance(value, Mapping) and isinstance(value.get("tum"), str):
            return {**value, "tum": self.path_value(at + ("tum",), key, value["tum"], workdir)}
        if key not in PATH_KEYS or not isinstance(value, str):
            return value
        target = embedded.locate(value, workdir).resolve()
        if key in ("map", "world") and not (target / "map.yaml").is_file():
            raise self.err(at, f"{key} folder {target} not found (no map.yaml; paths are "
                           f"relative to workdir {workdir})")  # fmt: skip
        if key == "route" and not target.is_file():
            raise self.err(at, f"route file {target} not found (relative to workdir {workdir})")
        return str(target)

    # ------------------------------------------------------------------ services

    def service(self, name: Any, body: Any, scenario: Mapping[str, Any], workdir: Path):
        at: KeyPath = ("services", name)
        self.chunk(at, name, "service name")
        body = self.mapping(at, body, _SERVICE)
        command = body.get("command")
        if command is not None:
            command = self.str_list(at + ("command",), command)
            if not command:
                raise self.err(at + ("command",), "empty command")
        kind = body.get("kind")
        if kind is None and command is None:
            raise self.err(at, f"missing 'kind' (one of: {', '.join(KINDS)})")
        if kind is not None and (kind not in KINDS and command is None):
            raise self.err(at + ("kind",), f"unknown kind {kind!r} (one of: {', '.join(KINDS)})")
        kind = kind or "service"
        optional = body.get("optional", False)
        if not isinstance(optional, bool):
            raise self.err(at + ("optional",), f"expected true or false, got {optional!r}")
        if command is None and not optional and not installed(kind):
            raise self.err(at + ("kind",), f"'raspectloc {kind}' is not installed (mark the "
                           "service 'optional: true' to run without it)")  # fmt: skip
        config = self.config(at, body, kind, scenario, workdir)
        restart = self.restart(at + ("restart",), body.get("restart"))
        after = self.str_list(at + ("after",), body.get("after"))
        on_dep = body.get("on_dependency_restart", "ignore")
        if on_dep not in ON_DEPENDENCY_RESTART:
            raise self.err(at + ("on_dependency_restart",),
                           f"{on_dep!r} is not one of {', '.join(ON_DEPENDENCY_RESTART)}")  # fmt: skip
        if on_dep != "ignore" and not after:
            raise self.err(at + ("on_dependency_restart",),
                           "needs an 'after' list (the dependencies it reacts to)")  # fmt: skip
        exit_with = body.get("exit_with", False)
        if not isinstance(exit_with, bool):
            raise self.err(at + ("exit_with",), f"expected true or false, got {exit_with!r}")
        if exit_with and restart.policy == "always":
            raise self.err(at + ("exit_with",), "an exit_with service cannot use policy 'always'")
        return ServiceSpec(
            name=name, kind=kind, config=config,
            after=after, restart=restart, exit_with=exit_with,
            health_timeout_s=self.number(at + ("health_timeout_s",),
                                         body.get("health_timeout_s", 30.0), 0.1),
            stop_timeout_s=self.number(at + ("stop_timeout_s",),
                                       body.get("stop_timeout_s", 5.0), 0.1),
            command=command, optional=optional,
            identity=None if body.get("identity") is None
            else self.chunk(at + ("identity",), body["identity"], "identity"),
            on_dependency_restart=on_dep,
            stop_after=self.str_list(at + ("stop_after",), body.get("stop_after")),
            root=None if body.get("robot") is None else self.robot_root(at + ("robot",), body["robot"]),
        )  # fmt: skip

    def robot_root(self, at: KeyPath, robot: Any) -> str:
        """``rsl/<robot>`` of a service's own ``robot:`` (one safe chunk)."""
        try:
            return keys.root_for(robot)
        except ConfigError as e:
            raise self.err(at, str(e)) from None

    def config(self, at: KeyPath, body: Mapping[str, Any], kind: str, scenario, workdir: Path):
        config = self.paths(
            at + ("config",), self.mapping(at + ("config",), body.get("config"), None), workdir
        )
        default_shared, selector = SCENARIO_TARGETS.get(kind, ((), None))
        shared = self.str_list(at + ("shared",), body.get("shared", list(default_shared)))
        for i, key in enumerate(shared):
            if key not in SCENARIO_KEYS:
                raise self.err(at + ("shared", i), f"{key!r} is not a scenario key")
        target = config
        if selector is not None:
            if config.get(selector, "sim") != "sim":
                shared = ()  # e.g. odometry from a TUM file: no simulated scenario
            else:
                sub = config.get("sim")
                target = dict(self.mapping(at + ("config", "sim"), sub, None)) if sub else {}
        for key in shared:
            if key in scenario:
                target.setdefault(key, scenario[key])
        if target is not config and target:
            config["sim"] = target
        if body.get("command") is None:
            self.check_with_service(at + ("config",), kind, config)
        return config

    def paths(self, at: KeyPath, value: Any, workdir: Path) -> Any:
        """``value`` with every ``map`` / ``route`` inside it checked and absolutised."""
        if isinstance(value, Mapping):
            return {
                k: self.paths(at + (k,), self.path_value(at + (k,), k, v, workdir), workdir)
                for k, v in value.items()
            }
        return value

    def check_with_service(self, at: KeyPath, kind: str, config: dict) -> None:
        """Let the service check its section now if its module offers ``validate_config``."""
        from services.cli import COMMANDS

        try:
            module = importlib.import_module(COMMANDS[kind][0])
        except (ImportError, KeyError):
            return  # not installed: reported elsewhere (or optional)
        check = getattr(module, "validate_config", None)
        if check is None:
            return
        try:
            check(config)
        except (ConfigError, ValueError) as e:
            raise self.err(at, str(e)) from None

    def restart(self, at: KeyPath, value: Any) -> RestartSpec:
        raw = self.mapping(at, value, _RESTART)
        policy = raw.get("policy", "on-failure")
        if policy not in ("on-failure", "always", "never"):
            raise self.err(at + ("policy",), f"{policy!r} is not on-failure, always or never")
        if "burst" in raw and "limit" in raw:
            raise self.err(at + ("limit",), "give 'burst' or its older name 'limit', not both")
        burst_key = "limit" if "limit" in raw else "burst"
        interval = raw.get("interval_s", math.inf)
        if isinstance(interval, bool) or not isinstance(interval, int | float) or interval <= 0:
            raise self.err(at + ("interval_s",), f"expected a number > 0 [s], got {interval!r}")
        return RestartSpec(
            policy=policy,
            burst=int(self.number(at + (burst_key,), raw.get(burst_key, 3), 0, integer=True)),
            interval_s=float(interval),
            backoff_s=self.number(at + ("backoff_s",), raw.get("backoff_s", 0.5), 0.0),
            backoff_max_s=self.number(at + ("backoff_max_s",), raw.get("backoff_max_s", 10.0), 0),
            reset_after_s=self.number(at + ("reset_after_s",), raw.get("reset_after_s", 60.0), 0),
        )

    def order(self, services: Mapping[str, ServiceSpec], skipped: set[str]) -> list[str]:
        """Dependency order (stable: file order among equals); unknown names and cycles fail."""
        for name, spec in services.items():
            for i, dep in enumerate(spec.after):
                if dep not in services and dep not in skipped:
                    raise self.err(("services", name, "after", i), f"no service named {dep!r}")
        done: list[str] = []
        visiting: list[str] = []

        def visit(name: str) -> None:
            if name in done or name in skipped:
                return
            if name in visiting:
                cycle = visiting[visiting.index(name) :] + [name]
                raise self.err(
                    ("services", name, "after"), "dependency cycle: " + " -> ".join(cycle)
                )
            visiting.append(name)
            for dep in services[name].after:
                visit(dep)
            visiting.pop()
            done.append(name)

        for name in services:
            visit(name)
        self.stop_order(services, skipped)
        return done

    def stop_order(self, services: Mapping[str, ServiceSpec], skipped: set[str]) -> None:
        """``stop_after`` names known services and has no cycle (see ``stop_stage_of``)."""
        for name, spec in services.items():
            for i, dep in enumerate(spec.stop_after):
                if dep not in services and dep not in skipped:
                    raise self.err(("services", name, "stop_after", i), f"no service named {dep!r}")
        try:
            stop_stage_of(services)
        except ValueError as e:
            first = str(e).split(" -> ")[0]
            raise self.err(("services", first, "stop_after"), f"stop cycle: {e}") from None

    # ------------------------------------------------------------------ routers and hosts

    def router(self, at: KeyPath, value: Any, root: str = "rsl/robot") -> BusConfig:
        raw = self.mapping(at, value, _ROUTER)
        listen = raw.get("listen")
        if isinstance(listen, str):
            listen = [listen]
        connect = raw.get("connect") or []
        if isinstance(connect, str):
            connect = [connect]
        if not listen:
            raise self.err(at, "missing 'listen' endpoint (e.g. tcp/127.0.0.1:7447)")
        for i, ep in enumerate(listen):
            if isinstance(ep, str) and ep.endswith(":0"):
                raise self.err(at + ("listen", i), "port 0: services need a fixed port to reach")
        options: dict[str, Any] = {}
        if "lease_s" in raw:
            # How soon this router declares a silent peer (a router across a cut link) gone;
            # Zenoh's default is 10 s. Each side expires the other by the lease it announces.
            options["transport/link/tx/lease"] = self.millis(at + ("lease_s",), raw["lease_s"], 0.5)
        if "reconnect_max_s" in raw:
            # Zenoh retries a lost connect endpoint with a growing period (up to 4 s by
            # default); capping it bounds the wait after a link comes back.
            most = self.millis(at + ("reconnect_max_s",), raw["reconnect_max_s"], 0.1)
            options["connect/retry"] = {"period_init_ms": min(most, 1000), "period_max_ms": most,
                                        "period_increase_factor": 2.0}  # fmt: skip
        try:
            return BusConfig(mode="router", listen=tuple(listen), connect=tuple(connect),
                             root=root, options=options)  # fmt: skip
        except ConfigError as e:
            key, _, rest = str(e).partition(": ")
            name, _, index = key.partition("[")
            sub: KeyPath = (name, int(index[:-1])) if index[:-1].isdigit() else (name,)
            raise self.err(at + sub, rest or str(e)) from None

    def routers(self, top: Mapping[str, Any], names: set[str]):
        """Router per host and each service's host; with no ``hosts:`` one router (key None)."""
        root = self.root(top)
        if "hosts" not in top:
            if "router" not in top:
                raise self.err((), "missing required key 'router'")
            return {None: self.router(("router",), top["router"], root)}, {}
        if "router" in top:
            raise self.err(("router",), "with 'hosts:' give each host its own 'router:'")
        hosts = self.mapping(("hosts",), top["hosts"], None)
        routers, host_of = {}, {}
        for host, body in hosts.items():
            at: KeyPath = ("hosts", host)
            self.chunk(at, host, "host name")
            body = self.mapping(at, body, _HOST)
            if "router" not in body:
                raise self.err(at, "missing 'router:'")
            routers[host] = self.router(at + ("router",), body["router"], root)
            for i, sname in enumerate(self.str_list(at + ("services",), body.get("services"))):
                if sname not in names:
                    raise self.err(at + ("services", i), f"no service named {sname!r}")
                if sname in host_of:
                    raise self.err(
                        at + ("services", i), f"{sname!r} is already on {host_of[sname]!r}"
                    )
                host_of[sname] = host
        for sname in names - set(host_of):
            raise self.err(("services", sname), "not assigned to any host under 'hosts:'")
        return routers, host_of

    # ------------------------------------------------------------------ security

    def security(self, top: Mapping[str, Any], workdir: Path, services) -> Security | None:
        """The ``security:`` section checked (CA and certificates must exist), or None."""
        if "security" not in top:
            for name, spec in services.items():
                if spec.identity is not None:
                    raise self.err(("services", name, "identity"), "needs a 'security:' section")
            return None
        at: KeyPath = ("security",)
        raw = self.mapping(at, top["security"], {"certs", "ca", "identities", "access"})
        certs = self.file_path(at + ("certs",), raw.get("certs", "."), workdir)
        ca = self.file_path(at + ("ca",), raw.get("ca", str(certs / "ca.pem")), workdir, True)
        listed = raw.get("identities")
        if isinstance(listed, list):
            listed = {n: None for n in self.str_list(at + ("identities",), listed)}
        listed = self.mapping(at + ("identities",), listed, None)
        if not listed:
            raise self.err(at + ("identities",), "no identities given (e.g. [robot, base])")
        identities = {n: self.identity(at + ("identities", n), n, v, certs, workdir)
                      for n, v in listed.items()}  # fmt: skip
        access = {}
        for name, body in self.mapping(at + ("access",), raw.get("access"), None).items():
            if name not in identities:
                raise self.err(at + ("access", name), f"{name!r} is not under identities")
            body = self.mapping(at + ("access", name), body, set(ACCESS_FIELDS))
            for i, robot in enumerate(self.str_list(at + ("access", name, "robots"),
                                                    body.get("robots", []))):  # fmt: skip
                self.chunk(at + ("access", name, "robots", i), robot, "robot")
            access[name] = Access(**{
                k: tuple(self.key_expr(at + ("access", name, k, i), e)
                         for i, e in enumerate(self.str_list(at + ("access", name, k), v)))
                for k, v in body.items()})  # fmt: skip
        for name, spec in services.items():
            if spec.identity is not None and spec.identity not in identities:
                raise self.err(("services", name, "identity"),
                               f"{spec.identity!r} is not under security.identities")  # fmt: skip
        return Security(ca, identities, access)

    def identity(self, at: KeyPath, name: Any, value: Any, certs: Path, workdir: Path):
        self.chunk(at, name, "identity")
        raw = self.mapping(at, value, {"certificate", "key"})
        cert = raw.get("certificate", str(certs / f"{name}.pem"))
        key = raw.get("key", str(certs / f"{name}-key.pem"))
        return TlsIdentity(
            name, self.file_path(at + ("certificate",), cert, workdir, True),
            self.file_path(at + ("key",), key, workdir),  # checked on its own host only
        )  # fmt: skip

    def file_path(self, at: KeyPath, value: Any, workdir: Path, must_exist: bool = False) -> Path:
        if not isinstance(value, str) or not value:
            raise self.err(at, f"expected a path, got {value!r}")
        path = (workdir / value).resolve()
        if must_exist and not path.is_file():
            raise self.err(at, f"{path} not found (relative to workdir {workdir}; make "
                           "certificates with raspectloc certs)")  # fmt: skip
        return path

    def key_expr(self, at: KeyPath, value: str) -> str:
        chunks = value.split("/")
        if value.startswith("/") or not all(chunks) or any(c in value for c in "#?$ "):
            raise self.err(at, f"{value!r} is not a key expression relative to the root")
        return value

    def secure_routers(self, top, routers, security: Security, root: str, services):
        """Routers with TLS (tls/ endpoints only) and the access control of ``security``."""
        from dataclasses import replace

        ids: dict[str | None, str] = {}
        for host, bus in routers.items():
            at: KeyPath = ("router",) if host is None else ("hosts", host, "router")
            body = top["router"] if host is None else top["hosts"][host]["router"]
            name = body.get("identity")
            if name not in security.identities:
                why = "missing" if name is None else f"{name!r} is not under security.identities"
                raise self.err(
                    at + (("identity",) if name else ()),
                    f"identity: {why} (a secure router needs its TLS identity)",
                )
            for field_name in ("listen", "connect"):
                for i, ep in enumerate(getattr(bus, field_name)):
                    if not ep.startswith("tls/"):
                        raise self.err(
                            at + (field_name, i),
                            f"{ep!r}: a secure deployment "
                            "uses tls/ endpoints only (plain tcp would bypass TLS)",
                        )
            ids[host] = name
        services_of: dict[str, set[str]] = {}
        carries: dict[str, set[str]] = {}
        for spec in services.values():
            ident = spec.identity or ids[spec.host]
            services_of.setdefault(ident, set()).add(spec.name)
            carries.setdefault(ids[spec.host], set()).add(ident)
        security = replace(security, router_identity=ids, services_of=services_of,
                           carries=carries)  # fmt: skip
        out = {}
        for host, bus in routers.items():
            options = {**bus.options, "transport/link/tls": security.tls(ids[host], True),
                       "access_control": security.acl(root)}  # fmt: skip
            out[host] = replace(bus, options=options)
            try:
                out[host].zenoh_config()
            except ConfigError as e:
                raise self.err(("security",), str(e)) from None
        return out, security


def _with_host(spec: ServiceSpec, host: str | None) -> ServiceSpec:
    from dataclasses import replace

    return replace(spec, host=host)
