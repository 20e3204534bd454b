"""Deployment files: schema, validation (naming file, line and key path) and the run plan.

A deployment (``deploy/*.yaml``) says which services run, in which order, on which host, with
which configuration, and how the supervisor restarts them. ``load_deployment`` checks the whole
file before anything starts; every problem is a ``ConfigError`` ``FILE:LINE: key.path: what``.
The schema is ``DeploymentFile``: frozen dataclasses of the file as written (``RouterFile``,
``ServiceFile``, ``RestartSpec``, ``SecurityFile``, ...), read by ``config.from_mapping``, whose
errors carry the key path that places them. The checks across the file (names in ``after`` and
``hosts``, cycles, paths, certificates, a service's own ``validate_config``) follow. The schema
is documented in ``deploy/README.md``; the shared ``scenario:`` values are merged into the
services as ``SCENARIO_TARGETS`` says (a service's own value wins). An optional
``security:`` section (deploy/secure.yaml) turns on mutual TLS on every link and Zenoh access
control in every router: see ``Security``.
"""

from __future__ import annotations

import importlib
import importlib.util
import math
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal

from raspectloc_common import embedded, keys
from raspectloc_common.bus import BusConfig
from raspectloc_common.config import KeyPath, from_mapping, key_error
from raspectloc_common.errors import ConfigError
from services.supervisor._located import load_located
from services.supervisor.security import Security, SecurityFile

KINDS = ("probe", "odometry", "localiser", "viewer", "recorder", "replay")
"""Service kinds: each runs as ``raspectloc <kind> --config FILE --name NAME``."""

ScenarioKey = Literal["map", "world", "route", "preset", "seed"]
SCENARIO_KEYS: tuple[str, ...] = typing.get_args(ScenarioKey)
"""Keys of the shared ``scenario:`` section (the fields of ``ScenarioFile``)."""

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

OnDependencyRestart = Literal["ignore", "notify", "restart"]
ON_DEPENDENCY_RESTART: tuple[str, ...] = typing.get_args(OnDependencyRestart)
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

    KEY_ALIASES = MappingProxyType({"limit": "burst"})
    """YAML's older key ``limit`` for ``burst`` (``config.from_mapping``; not both)."""

    def __post_init__(self) -> None:
        _at_least(self, 0, "burst", integer=True)
        if not self.interval_s > 0:
            raise key_error(("interval_s",), f"expected a number > 0 [s], got {self.interval_s!r}")
        _at_least(self, 0, "backoff_s", "backoff_max_s", "reset_after_s")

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
    on_dependency_restart: OnDependencyRestart = "ignore"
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


def _at_least(obj: Any, low: float, *names: str, integer: bool = False) -> None:
    """Each field ``names`` of ``obj`` is None or >= ``low`` (else a ``key_error`` naming it)."""
    for name in names:
        value = getattr(obj, name)
        if value is not None and not value >= low:
            what = "an integer" if integer else "a number"
            raise key_error((name,), f"expected {what} >= {low:g}, got {value!r}")


def _checked(at: KeyPath, check: Callable[..., Any], *args: Any) -> Any:
    """``check(*args)``; its ConfigError (e.g. from ``keys.validate_chunk``) names ``at``."""
    try:
        return check(*args)
    except ConfigError as e:
        raise key_error(at, str(e)) from None


# ---------------------------------------------------------------- the file as written (schema)


@dataclass(frozen=True)
class RouterFile:
    """``router:`` (or ``hosts.<host>.router:``); an endpoint list may be one string."""

    listen: tuple[str, ...] | str | None = None
    connect: tuple[str, ...] | str | None = None
    identity: str | None = None
    """Its TLS identity (a secure deployment's routers need one)."""
    lease_s: float | None = None
    reconnect_max_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("listen", "connect"):
            value = getattr(self, name) or ()
            object.__setattr__(self, name, (value,) if isinstance(value, str) else value)
        if not self.listen:
            raise ValueError("missing 'listen' endpoint (e.g. tcp/127.0.0.1:7447)")
        for i, ep in enumerate(self.listen):
            if ep.endswith(":0"):
                raise key_error(("listen", i), "port 0: services need a fixed port to reach")
        BusConfig(mode="router", listen=self.listen, connect=self.connect)  # the endpoint rules
        _at_least(self, 0.5, "lease_s")
        _at_least(self, 0.1, "reconnect_max_s")
        for name in ("lease_s", "reconnect_max_s"):
            if not math.isfinite(getattr(self, name) or 0):
                raise key_error((name,), f"expected a finite number, got {getattr(self, name)!r}")

    def bus(self, root: str) -> BusConfig:
        options: dict[str, Any] = {}
        if self.lease_s is not None:
            # How soon this router declares a silent peer (a router across a cut link) gone;
            # Zenoh's default is 10 s. Each side expires the other by the lease it announces.
            options["transport/link/tx/lease"] = round(self.lease_s * 1000)
        if self.reconnect_max_s is not None:
            # Zenoh retries a lost connect endpoint with a growing period (up to 4 s by
            # default); capping it bounds the wait after a link comes back.
            most = round(self.reconnect_max_s * 1000)
            options["connect/retry"] = {"period_init_ms": min(most, 1000), "period_max_ms": most,
                                        "period_increase_factor": 2.0}  # fmt: skip
        return BusConfig(mode="router", listen=self.listen, connect=self.connect,
                         root=root, options=options)  # fmt: skip


@dataclass(frozen=True)
class HostFile:
    """``hosts.<host>:``: its router and the services it runs."""

    router: RouterFile | None = None
    services: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if self.router is None:
            raise ValueError("missing 'router:'")
        object.__setattr__(self, "services", self.services or ())


@dataclass(frozen=True)
class ScenarioFile:
    """``scenario:`` (``SCENARIO_TARGETS``); ``route``: a TUM file or RouteParams mapping."""

    map: str | None = None
    world: str | None = None
    route: str | Mapping[str, Any] | None = None
    preset: str | None = None
    seed: int | None = None


@dataclass(frozen=True)
class ServiceFile:
    """``services.<name>:`` as written; the fields mean what ``ServiceSpec``'s do, and
    ``shared`` (None: its kind's, ``SCENARIO_TARGETS``) the scenario keys it takes."""

    kind: str | None = None
    config: Mapping[str, Any] | None = None
    after: tuple[str, ...] | None = ()
    restart: RestartSpec = field(default_factory=RestartSpec)
    exit_with: bool = False
    health_timeout_s: float = 30.0
    stop_timeout_s: float = 5.0
    command: tuple[str, ...] | None = None
    optional: bool = False
    shared: tuple[ScenarioKey, ...] | None = None
    identity: str | None = None
    on_dependency_restart: OnDependencyRestart = "ignore"
    stop_after: tuple[str, ...] | None = ()
    robot: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "after", self.after or ())
        object.__setattr__(self, "stop_after", self.stop_after or ())
        object.__setattr__(self, "config", {} if self.config is None else self.config)
        if not isinstance(self.config, Mapping):
            raise key_error(("config",), f"expected a mapping, got {type(self.config).__name__}")
        if self.command is not None and not self.command:
            raise key_error(("command",), "empty command")
        if self.kind is None and self.command is None:
            raise ValueError(f"missing 'kind' (one of: {', '.join(KINDS)})")
        if self.kind is not None and self.kind not in KINDS and self.command is None:
            raise key_error(("kind",), f"unknown kind {self.kind!r} (one of: {', '.join(KINDS)})")
        if self.on_dependency_restart != "ignore" and not self.after:
            raise key_error(("on_dependency_restart",),
                            "needs an 'after' list (the dependencies it reacts to)")  # fmt: skip
        if self.exit_with and self.restart.policy == "always":
            raise key_error(("exit_with",), "an exit_with service cannot use policy 'always'")
        _at_least(self, 0.1, "health_timeout_s", "stop_timeout_s")
        if self.identity is not None:
            _checked(("identity",), keys.validate_chunk, self.identity, "identity")
        if self.robot is not None:
            _checked(("robot",), keys.root_for, self.robot)


@dataclass(frozen=True)
class DeploymentFile:
    """A deployment file as written (``deploy/README.md``); ``root`` ends up the key root."""

    deployment: str | None = None
    root: str | None = None
    robot: str | None = None
    workdir: str | None = None
    router: RouterFile | None = None
    hosts: Mapping[str, HostFile] | None = None
    scenario: ScenarioFile = field(default_factory=ScenarioFile)
    services: Mapping[str, ServiceFile] | None = None
    security: SecurityFile | None = None

    def __post_init__(self) -> None:
        for required in ("deployment", "services"):
            if getattr(self, required) is None:
                raise ValueError(f"missing required key {required!r}")
        _checked(("deployment",), keys.validate_chunk, self.deployment, "deployment")
        if not self.services:
            raise key_error(("services",), "no services given")
        for name in self.services:
            _checked(("services", name), keys.validate_chunk, name, "service name")
        if self.root is not None and self.robot is not None:
            raise key_error(("robot",), "give either 'root' or 'robot', not both")
        if self.root is not None:
            object.__setattr__(self, "root", _checked(("root",), keys.validate_root, self.root))
        else:
            robot = keys.DEFAULT_ROBOT if self.robot is None else self.robot
            object.__setattr__(self, "root", _checked(("robot",), keys.root_for, robot))
        if self.hosts is None and self.router is None:
            raise ValueError("missing required key 'router'")
        if self.hosts is not None and self.router is not None:
            raise key_error(("router",), "with 'hosts:' give each host its own 'router:'")
        for host in self.hosts or {}:
            _checked(("hosts", host), keys.validate_chunk, host, "host name")


# ---------------------------------------------------------------- checks across the file


def load_deployment(path: str | Path) -> Deployment:
    """Read and validate the deployment file ``path`` (see the module docstring)."""
    doc = load_located(path)
    try:
        file = from_mapping(DeploymentFile, doc.data)
        if file.security is None and "security" in doc.data:  # written, but empty
            raise key_error(("security",), "no identities given (e.g. [robot, base])")
        return _deployment(file, doc.path)
    except ConfigError as e:  # its key path gives the line
        raise doc.error(e.key_path, e.reason) from None


def _deployment(file: DeploymentFile, path: Path) -> Deployment:
    """The run plan of a file read; each problem is a ``key_error`` naming its key path."""
    workdir = Path.cwd() if file.workdir is None else (path.parent / file.workdir).resolve()
    if not workdir.is_dir():
        raise key_error(("workdir",), f"{workdir} is not a folder")
    scenario = {k: _path_value(("scenario", k), k, v, workdir) for k in SCENARIO_KEYS
                if (v := getattr(file.scenario, k)) is not None}  # fmt: skip
    services = {n: _service(n, s, scenario, workdir) for n, s in file.services.items()}
    skipped = [n for n, s in services.items()
               if s.optional and s.command is None and not installed(s.kind)]  # fmt: skip
    routers, host_of = _routers(file)
    services = {n: replace(s, host=host_of.get(n)) for n, s in services.items() if n not in skipped}
    order = _start_order(services, set(skipped))
    security = None
    if file.security is not None:
        try:
            security = file.security.security(workdir)
        except ConfigError as e:  # its key path is relative to security:
            raise key_error(("security", *e.key_path), e.reason) from None
    for name, spec in services.items():
        at = ("services", name, "identity")
        if spec.identity is not None and security is None:
            raise key_error(at, "needs a 'security:' section")
        if spec.identity is not None and spec.identity not in security.identities:
            raise key_error(at, f"{spec.identity!r} is not under security.identities")
    if security is not None:
        routers, security = _secure_routers(file, routers, security, services)
    return Deployment(file.deployment, path, file.root, workdir, routers,
                      {n: services[n] for n in order}, tuple(skipped), security)  # fmt: skip


def _path_value(at: KeyPath, key: str, value: Any, workdir: Path) -> Any:
    """Check and absolutise a ``map`` folder or ``route`` file; other values unchanged.

    ``route`` may be a RouteParams mapping (``raspectloc_common.sim.route``): its ``tum``
    file is checked; waypoints pass unchanged.
    """
    if key == "route" and isinstance(value, Mapping) and isinstance(value.get("tum"), str):
        return {**value, "tum": _path_value(at + ("tum",), key, value["tum"], workdir)}
    if key not in PATH_KEYS or not isinstance(value, str):
        return value
    target = embedded.locate(value, workdir).resolve()
    if key in ("map", "world") and not (target / "map.yaml").is_file():
        raise key_error(at, f"{key} folder {target} not found (no map.yaml; paths are "
                        f"relative to workdir {workdir})")  # fmt: skip
    if key == "route" and not target.is_file():
        raise key_error(at, f"route file {target} not found (relative to workdir {workdir})")
    return str(target)


def _paths(at: KeyPath, value: Any, workdir: Path) -> Any:
    """``value`` with every ``map`` / ``route`` inside it checked and absolutised."""
    if isinstance(value, Mapping):
        return {k: _paths(at + (k,), _path_value(at + (k,), k, v, workdir), workdir)
                for k, v in value.items()}  # fmt: skip
    return value


def _service(name: str, body: ServiceFile, scenario, workdir: Path) -> ServiceSpec:
    at: KeyPath = ("services", name)
    kind = body.kind or "service"
    if body.command is None and not body.optional and not installed(kind):
        raise key_error(at + ("kind",), f"'raspectloc {kind}' is not installed (mark the "
                        "service 'optional: true' to run without it)")  # fmt: skip
    return ServiceSpec(
        name=name, kind=kind, config=_config(at, body, kind, scenario, workdir),
        after=body.after, restart=body.restart, exit_with=body.exit_with,
        health_timeout_s=body.health_timeout_s, stop_timeout_s=body.stop_timeout_s,
        command=body.command, optional=body.optional, identity=body.identity,
        on_dependency_restart=body.on_dependency_restart, stop_after=body.stop_after,
        root=None if body.robot is None else keys.root_for(body.robot),
    )  # fmt: skip


def _config(at: KeyPath, body: ServiceFile, kind: str, scenario, workdir: Path) -> dict:
    """The service's config section: paths absolute, the scenario merged in, then checked."""
    config = _paths(at + ("config",), body.config, workdir)
    default_shared, selector = SCENARIO_TARGETS.get(kind, ((), None))
    shared = default_shared if body.shared is None else body.shared
    target = config
    if selector is not None:
        if config.get(selector, "sim") != "sim":
            shared = ()  # e.g. odometry from a TUM file: no simulated scenario
        else:
            sub = config.get("sim")
            if sub and not isinstance(sub, Mapping):
                raise key_error(at + ("config", "sim"), f"expected a mapping, got {sub!r}")
            target = dict(sub) if sub else {}
    for key in shared:
        if key in scenario:
            target.setdefault(key, scenario[key])
    if target is not config and target:
        config["sim"] = target
    if body.command is None:
        _check_with_service(at + ("config",), kind, config)
    return config


def _check_with_service(at: KeyPath, kind: str, config: dict) -> None:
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
        raise key_error(at, str(e)) from None


def _start_order(services: Mapping[str, ServiceSpec], skipped: set[str]) -> list[str]:
    """Dependency order (stable: file order among equals); unknown names and cycles fail, in
    ``after`` and in ``stop_after`` (see ``stop_stage_of``)."""
    for name, spec in services.items():
        for what in ("after", "stop_after"):
            for i, dep in enumerate(getattr(spec, what)):
                if dep not in services and dep not in skipped:
                    raise key_error(("services", name, what, i), f"no service named {dep!r}")
    done: list[str] = []
    visiting: list[str] = []

    def visit(name: str) -> None:
        if name in done or name in skipped:
            return
        if name in visiting:
            cycle = " -> ".join([*visiting[visiting.index(name) :], name])
            raise key_error(("services", name, "after"), f"dependency cycle: {cycle}")
        visiting.append(name)
        for dep in services[name].after:
            visit(dep)
        visiting.pop()
        done.append(name)

    for name in services:
        visit(name)
    try:
        stop_stage_of(services)
    except ValueError as e:
        first = str(e).split(" -> ")[0]
        raise key_error(("services", first, "stop_after"), f"stop cycle: {e}") from None
    return done


def _routers(file: DeploymentFile) -> tuple[dict[str | None, BusConfig], dict[str, str]]:
    """Router per host and each service's host; with no ``hosts:`` one router (key None)."""
    if file.hosts is None:
        return {None: file.router.bus(file.root)}, {}
    routers: dict[str | None, BusConfig] = {}
    host_of: dict[str, str] = {}
    for host, body in file.hosts.items():
        routers[host] = body.router.bus(file.root)
        for i, sname in enumerate(body.services):
            at = ("hosts", host, "services", i)
            if sname not in file.services:
                raise key_error(at, f"no service named {sname!r}")
            if sname in host_of:
                raise key_error(at, f"{sname!r} is already on {host_of[sname]!r}")
            host_of[sname] = host
    for sname in file.services:
        if sname not in host_of:
            raise key_error(("services", sname), "not assigned to any host under 'hosts:'")
    return routers, host_of


def _secure_routers(file: DeploymentFile, routers, security: Security, services):
    """Routers with TLS (tls/ endpoints only) and the access control of ``security``."""
    ids: dict[str | None, str] = {}
    for host, bus in routers.items():
        at: KeyPath = ("router",) if host is None else ("hosts", host, "router")
        name = (file.router if host is None else file.hosts[host].router).identity
        if name not in security.identities:
            why = "missing" if name is None else f"{name!r} is not under security.identities"
            raise key_error(at + (("identity",) if name else ()),
                            f"identity: {why} (a secure router needs its TLS identity)")  # fmt: skip
        for field_name in ("listen", "connect"):
            for i, ep in enumerate(getattr(bus, field_name)):
                if not ep.startswith("tls/"):
                    raise key_error(at + (field_name, i), f"{ep!r}: a secure deployment uses "
                                    "tls/ endpoints only (plain tcp would bypass TLS)")  # fmt: skip
        ids[host] = name
    services_of: dict[str, set[str]] = {}
    carries: dict[str, set[str]] = {}
    for spec in services.values():
        ident = spec.identity or ids[spec.host]
        services_of.setdefault(ident, set()).add(spec.name)
        carries.setdefault(ids[spec.host], set()).add(ident)
    security = replace(security, router_identity=ids, services_of=services_of, carries=carries)
    out = {}
    for host, bus in routers.items():
        options = {**bus.options, "transport/link/tls": security.tls(ids[host], True),
                   "access_control": security.acl(file.root)}  # fmt: skip
        out[host] = replace(bus, options=options)
        try:
            out[host].zenoh_config()
        except ConfigError as e:
            raise key_error(("security",), str(e)) from None
    return out, security
