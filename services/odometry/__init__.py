"""The odometry service: an odometry source behind Zenoh (``raspectloc odometry --config FILE``).

Members:

- ``cli``: command line and config file (``--help`` shows an example config).
- ``service``: ``OdometryServiceParams``, ``parse_section``, ``main``: declares the source's
  inputs, then the health token, then runs the source; exits 0 when it ends (so a
  deployment can mark the service ``exit_with``) or on SIGINT/SIGTERM.
- ``sources``: the ``OdometrySource`` Protocol and the ``SOURCES`` table (``sim``, ``tum``);
  ``TumSource`` with ``TumSourceParams``.
- ``sim``: ``SimSource`` with ``SimSourceParams``; ``plan`` (what is published before each
  clock tick) and ``Progress`` (the lock-step counter from Diagnostics).

Keys under the root: publishes ``odom`` (Odometry, odom frame), and for ``sim`` also
``sim/truth`` (Truth, map frame) and ``sim/clock`` (Clock); the ``sim`` source in lock-step
subscribes ``loc/diagnostics`` (Diagnostics, counter ``scans_processed``). Health token
``@health/<name>``. All stamps are simulation (or file) time in integer nanoseconds.
"""
