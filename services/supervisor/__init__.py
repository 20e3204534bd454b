"""The supervisor: ``raspectloc up DEPLOY.yaml`` runs a deployment of services.

Members:

- ``deployment``: the deployment file schema; ``load_deployment(path) -> Deployment`` validates
  the whole file (unknown keys, kinds, ``after`` names, cycles, endpoints, map folders) and
  raises ``ConfigError`` naming the file, line and key path; ``SCENARIO_TARGETS`` says which
  shared ``scenario:`` keys go into which services.
- ``process``: ``ChildProcess`` (one run of a service in its own process group, output forwarded
  as ``[name] line``, stop by SIGINT -> SIGTERM -> SIGKILL) and ``LineSink``.
- ``runner``: ``Supervisor(deployment, host, run_dir, sink).run() -> int``: opens the router
  session, starts services in dependency order behind their health tokens, restarts per policy,
  detects hung services, stops everything on a signal or when an ``exit_with`` service ends.
- ``cli``: the ``raspectloc up`` command (``--dry-run`` prints the plan).

The schema with an annotated example is in ``deploy/README.md``.
"""
