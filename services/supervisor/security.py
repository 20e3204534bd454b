"""Mutual TLS and Zenoh access control for a secure deployment (``security:``, deploy/secure.yaml).

``Security`` holds the CA, the identities (certificate CN = identity name) and what each identity
may send; it renders the ``transport/link/tls`` settings of a session and the ``access_control``
of a router. ``SecurityFile`` is the section as written (read by ``config.from_mapping`` with the
rest of the deployment file); its ``security(workdir)`` is the checked model.

Fleets: an identity whose access names ``robots`` is confined to those robots' key roots
(``keys.root_for(robot)``): it may send, read and subscribe there and nowhere else, so robot
A's certificate can neither publish on, call, serve, nor even read robot B's keys on a router
they share (tests/services/test_fleet_isolation.py). An identity without ``robots`` works under
the deployment's own root, as before.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from raspectloc_common import keys
from raspectloc_common.config import key_error
from raspectloc_common.errors import ConfigError

ACL_MESSAGES = (
    "put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
    "liveliness_token", "declare_liveliness_subscriber", "liveliness_query",
)  # fmt: skip
"""Every message type Zenoh's access control filters."""
_SUBSCRIBE = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")
ACCESS_RIGHTS: dict[str, tuple[str, ...]] = {
    "publish": ("put", "delete"),
    "serve": ("declare_queryable", "reply"),
    "call": ("query",),
}
"""Access entry field -> the ingress messages it allows on its keys."""
ACCESS_FIELDS = (*ACCESS_RIGHTS, "robots")
"""Every field of an access entry (``security.access.<identity>`` in a deployment)."""


@dataclass(frozen=True)
class TlsIdentity:
    """One TLS identity: certificate (CN = name) and private key, absolute paths."""

    name: str
    certificate: Path
    key: Path


@dataclass(frozen=True)
class Access:
    """What one identity may send into the network (key expressions relative to the root)."""

    publish: tuple[str, ...] = ()
    """Keys it may put / delete on."""
    serve: tuple[str, ...] = ()
    """Keys it may answer queries on (declare a queryable, reply)."""
    call: tuple[str, ...] = ()
    """Keys it may query."""
    robots: tuple[str, ...] = ()
    """Robots whose key roots (``rsl/<robot>``) the keys above are under, and the only roots
    it may read; empty = the deployment's root (and it reads everything there)."""

    def __post_init__(self) -> None:
        for i, robot in enumerate(self.robots):
            try:
                keys.validate_chunk(robot, "robot")
            except ConfigError as e:
                raise key_error(("robots", i), str(e)) from None
        for what in ACCESS_RIGHTS:
            for i, expr in enumerate(getattr(self, what)):
                chunks = expr.split("/")
                if expr.startswith("/") or not all(chunks) or any(c in expr for c in "#?$ "):
                    raise key_error(
                        (what, i), f"{expr!r} is not a key expression relative to the root"
                    )

    def roots(self, default: list[str]) -> list[str]:
        """The key roots this entry applies to (``default``: the deployment's)."""
        return [keys.root_for(r) for r in self.robots] or list(default)


@dataclass(frozen=True)
class IdentityFile:
    """``security.identities.<name>:`` as written; default ``<certs>/<name>[-key].pem``."""

    certificate: str | None = None
    key: str | None = None


@dataclass(frozen=True)
class SecurityFile:
    """The ``security:`` section as written (``config.from_mapping``); ``identities`` may be a
    list of names (each with its default files). Paths are relative to the workdir."""

    certs: str = "."
    ca: str | None = None
    """Default: ``<certs>/ca.pem``."""
    identities: Mapping[str, IdentityFile] | tuple[str, ...] | None = None
    access: Mapping[str, Access] | None = None

    def __post_init__(self) -> None:
        ids = self.identities or {}
        if isinstance(ids, tuple):
            ids = {name: IdentityFile() for name in ids}
        object.__setattr__(self, "identities", ids)
        object.__setattr__(self, "access", self.access or {})
        if not ids:
            raise key_error(("identities",), "no identities given (e.g. [robot, base])")
        for name in ids:
            try:
                keys.validate_chunk(name, "identity")
            except ConfigError as e:
                raise key_error(("identities", name), str(e)) from None
        for name in self.access:
            if name not in ids:
                raise key_error(("access", name), f"{name!r} is not under identities")

    def security(self, workdir: Path) -> Security:
        """The model, paths absolute; the CA and the certificates must exist (the keys are
        checked on their own hosts, ``Deployment.check_files``). Errors name the key."""
        certs = _path(("certs",), self.certs, workdir)
        ca = _path(("ca",), _or(self.ca, certs / "ca.pem"), workdir, must_exist=True)
        identities = {}
        for name, ident in self.identities.items():
            at = ("identities", name)
            cert = _or(ident.certificate, certs / f"{name}.pem")
            key = _or(ident.key, certs / f"{name}-key.pem")
            identities[name] = TlsIdentity(
                name, _path((*at, "certificate"), cert, workdir, must_exist=True),
                _path((*at, "key"), key, workdir),
            )  # fmt: skip
        return Security(ca, identities, self.access)


def _or(value: str | None, default: Path) -> str:
    return str(default) if value is None else value


def _path(at: tuple[str, ...], value: str, workdir: Path, must_exist: bool = False) -> Path:
    if not value:
        raise key_error(at, f"expected a path, got {value!r}")
    path = (workdir / value).resolve()
    if must_exist and not path.is_file():
        raise key_error(at, f"{path} not found (relative to workdir {workdir}; make "
                        "certificates with raspectloc certs)")  # fmt: skip
    return path


@dataclass(frozen=True)
class Security:
    """The ``security:`` section: CA, identities, access rules, router identity per host."""

    ca: Path
    identities: Mapping[str, TlsIdentity]
    access: Mapping[str, Access]
    router_identity: Mapping[str | None, str] = field(default_factory=dict)
    """Host -> the identity its router (and by default its services) uses."""
    services_of: Mapping[str, set[str]] = field(default_factory=dict)
    """Identity -> services connecting with it (their health tokens are its to declare)."""
    carries: Mapping[str, set[str]] = field(default_factory=dict)
    """Router identity -> identities of its host's services (it relays their traffic)."""

    def tls(self, identity: str, router: bool) -> dict[str, Any]:
        """Zenoh ``transport/link/tls`` settings for ``identity`` (mutual TLS both ways)."""
        ident = self.identities[identity]
        cert, key = str(ident.certificate), str(ident.key)
        tls = {"root_ca_certificate": str(self.ca), "enable_mtls": True,
               "connect_certificate": cert, "connect_private_key": key,
               "verify_name_on_connect": True}  # fmt: skip
        if router:
            tls.update(listen_certificate=cert, listen_private_key=key)
        return tls

    def acl(self, root: str | Sequence[str]) -> dict[str, Any]:
        """Zenoh ``access_control`` for a router: deny by default; known identities may read.

        ``root``: the deployment's key root, or several (a deployment whose services work
        under several robots' roots): an identity not confined to ``robots`` works under all.

        Each identity may send what its ``access`` entry allows, declare the health tokens of
        the services using it, and, as a host's router identity, all that its host's services
        may (the next router sees the relayed traffic as coming from that router). An identity
        confined to ``robots`` reads and subscribes only under their roots (module docstring);
        the others read everything under ``root``.
        """
        default = [root] if isinstance(root, str) else list(root)
        rules = [
            _rule("read", ACL_MESSAGES, "egress", _everything(default)),
            _rule("subscribe", _SUBSCRIBE, "ingress", _everything(default)),
        ]
        confined = {n for n, a in self.access.items() if a.robots}
        for name in sorted(confined):
            scope = _everything(self.access[name].roots(default))
            rules.append(_rule(f"{name}/read", ACL_MESSAGES, "egress", scope))
            rules.append(_rule(f"{name}/subscribe", _SUBSCRIBE, "ingress", scope))
        for name, access in self.access.items():
            roots = access.roots(default)
            for what, messages in ACCESS_RIGHTS.items():
                exprs = [keys.join(r, k) for r in roots for k in getattr(access, what)]
                if exprs:
                    rules.append(_rule(f"{name}/{what}", messages, "ingress", exprs))
        for name in self.identities:
            services = sorted(self.services_of.get(name, set()))
            roots = self.access[name].roots(default) if name in self.access else default
            if services:
                health = [keys.join(r, f"{keys.HEALTH}/{s}") for r in roots for s in services]
                rules.append(_rule(f"{name}/health", ("liveliness_token",), "ingress", health))
        policies = []
        for name in self.identities:
            carried = {name} | self.carries.get(name, set())
            shared = ["read", "subscribe"] if carried - confined else []
            own = [r["id"] for r in rules[2:] if r["id"].partition("/")[0] in carried]
            policies.append({"rules": [*shared, *own], "subjects": [name]})
        subjects = [{"id": n, "cert_common_names": [n]} for n in self.identities]
        return {"enabled": True, "default_permission": "deny", "rules": rules,
                "subjects": subjects, "policies": policies}  # fmt: skip


def _everything(roots: list[str]) -> list[str]:
    """Key expressions of every key under ``roots``, health tokens and the supervisor's notices
    included (``**`` does not match a chunk starting with ``@``)."""
    verbatim = (keys.HEALTH, keys.SUPERVISOR)
    return [
        e for r in roots for e in (keys.join(r, "**"), *(keys.join(r, v + "/**") for v in verbatim))
    ]


def _rule(rid: str, messages: tuple[str, ...], flow: str, exprs: list[str]) -> dict[str, Any]:
    return {"id": rid, "messages": list(messages), "flows": [flow], "permission": "allow",
            "key_exprs": exprs}  # fmt: skip
