"""The replay service: an MCAP recording back onto the bus.

Members:
- ``service``: ``ReplayParams`` (the ``replay`` config section), ``Player`` (timing, pause,
  step), ``run_replay(params, bus_config, name, stop)``, ``remap_topic``.
- ``cli``: ``raspectloc replay IN.mcap ...`` (also the ``replay`` service kind with
  ``--config FILE --name NAME``).

Keys written: every recorded topic (remapped) under the root, ``sim/clock`` with ``--clock``.
Queryable: ``srv/replay/control`` (ReplayControlRequest -> ReplayControlReply).
"""
