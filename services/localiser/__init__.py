"""The localiser service (``raspectloc localiser``): the filter engine behind Zenoh.

- ``params``: ``LocaliserParams``, ``InitialPoseParams`` and ``load_config`` (the strict YAML).
- ``feeder``: bus data to engine input (ns <-> s stamps, odometry in the offline runner's
  chunks, ProbeScan -> Scan) and latency percentiles; no Zenoh.
- ``state``: the saved last pose (``save_state`` atomic, ``load_state`` strict).
- ``service``: ``LocaliserService``, subscriptions, queryables and the single-threaded loop.
- ``cli``: ``add_arguments`` / ``run`` for the ``raspectloc`` dispatcher.
"""
