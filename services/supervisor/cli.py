"""Run a deployment: open the router, start the services in order, restart them, stop them all.

The deployment file is checked completely before anything starts; an error names the file, the
line and the key. Each service's output is forwarded prefixed with ``[name]``; its config file
and a copy of its output go to the run folder (--log-dir, default a new temporary folder).
SIGINT or SIGTERM stops every service (SIGINT, then SIGTERM, then SIGKILL), stage by stage:
sources, then the localiser, the viewer, the recorder last, and exits 0; giving up on a
service that keeps failing (more restarts than its budget) exits 1. Schema and examples: deploy/README.md.

A shipped deployment can be named without a path (sim, split, replay, secure: the package's
copies of the repository's deploy/*.yaml). Services run in the deployment's workdir (default:
the folder you start in); relative paths in the file start there, and a map such as
maps/hotel that is not there is the embedded one.

Examples:
  raspectloc up sim
  raspectloc up deploy/sim.yaml --dry-run
  raspectloc up split --host robot      # on the robot; '--host base' on the other
"""

from __future__ import annotations

import argparse
import signal
import sys
import tempfile
from pathlib import Path

import yaml

from raspectloc_common import embedded
from raspectloc_common.errors import ConfigError
from services.supervisor.deployment import Deployment, load_deployment, stop_stage_of
from services.supervisor.process import LineSink
from services.supervisor.restarts import RestartBudget
from services.supervisor.runner import Supervisor, command_for, substitute


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "deployment",
        help="deployment file (YAML), or a shipped deployment's name: "
        + ", ".join(embedded.deployments()),
    )
    parser.add_argument(
        "--dry-run", action="store_true", help="validate and print the plan; start nothing"
    )
    parser.add_argument(
        "--log-dir", type=Path, help="run folder for configs and logs (default: a new temp folder)"
    )
    parser.add_argument(
        "--host", help="host whose services to start (deployments with 'hosts:' need it)"
    )


def run(args: argparse.Namespace) -> int:
    dep = load_deployment(embedded.deployment(args.deployment))
    host = _check_host(dep, args.host, args.dry_run)
    if args.dry_run:
        run_dir = args.log_dir or Path("RUN")
        hosts = [host] if host is not None or not dep.hosts else list(dep.hosts)
        print("\n".join(plan_lines(dep, hosts, run_dir)))
        return 0
    run_dir = (args.log_dir or Path(tempfile.mkdtemp(prefix=f"raspectloc-{dep.name}-"))).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    supervisor = Supervisor(dep, host, run_dir, LineSink(sys.stdout))
    where = f" on host {host}" if host else ""
    supervisor.say(f"deployment {dep.name}{where}, root {dep.root}, run folder {run_dir}")
    for name in dep.skipped:
        supervisor.say(f"{name}: skipped (optional, kind not installed)")

    def on_signal(signum: int, _frame: object) -> None:
        supervisor.request_stop(f"{signal.Signals(signum).name} received")

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return supervisor.run()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _check_host(dep: Deployment, host: str | None, dry_run: bool) -> str | None:
    if not dep.hosts:
        if host is not None:
            raise ConfigError(f"{dep.path}: --host {host}: this deployment has no 'hosts:'")
        return None
    if host is None:
        if dry_run:
            return None
        raise ConfigError(
            f"{dep.path}: choose the host to start with --host ({', '.join(dep.hosts)})"
        )
    if host not in dep.hosts:
        raise ConfigError(f"{dep.path}: --host {host}: not one of {', '.join(dep.hosts)}")
    return host


def plan_lines(dep: Deployment, hosts: list[str | None], run_dir: Path) -> list[str]:
    """Human-readable plan: routers, services in start order, commands and configs."""
    lines = [f"deployment {dep.name} ({dep.path}): root {dep.root}, workdir {dep.workdir}"]
    lines += [f"  skipped (optional, not installed): {n}" for n in dep.skipped]
    for host in hosts:
        router = dep.routers[host]
        connect = ", ".join(router.connect) or "-"
        lines.append(f"host {host or '(this one)'}: router listen {', '.join(router.listen)}; "
                     f"connect {connect}")  # fmt: skip
        stage = stop_stage_of(dep.services)
        for i, spec in enumerate(dep.on_host(host), 1):
            r = spec.restart
            flags = [f"after {', '.join(spec.after)}" if spec.after else "no dependencies",
                     f"restart {r.policy} ({RestartBudget(r).describe()}, backoff "
                     f"{r.backoff_s:g} s)",
                     f"health timeout {spec.health_timeout_s:g} s",
                     f"stop stage {stage[spec.name]}"]  # fmt: skip
            if spec.on_dependency_restart != "ignore":
                flags.append(f"on dependency restart: {spec.on_dependency_restart}")
            if spec.exit_with:
                flags.append("exit_with")
            lines.append(f"  {i}. {spec.name} ({spec.kind}): " + "; ".join(flags))
            cfg = run_dir / "config" / f"{spec.name}.yaml"
            lines.append("     $ " + " ".join(command_for(spec, cfg)))
            table = {"{run_dir}": str(run_dir), "{deployment_file}": str(dep.path.resolve())}
            body = {
                "bus": dep.client_bus(host, spec.name),
                spec.kind: substitute(spec.config, table),
            }
            text = yaml.safe_dump(body, sort_keys=False, default_flow_style=None).rstrip()
            lines += ["     | " + line for line in text.splitlines()]
    return lines
