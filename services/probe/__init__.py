"""The probe service: a Raman probe driver behind Zenoh (``raspectloc probe --config FILE``).

Members:

- ``cli``: command line and config file (``--help`` shows an example config).
- ``service``: ``ProbeServiceParams``, ``parse_section``, ``main``: declares the keys, then the
  health token, then publishes what the driver reads until SIGINT/SIGTERM.
- ``drivers``: the ``ProbeDriver`` Protocol, ``ScanChunk``, ``SimClock`` and the ``DRIVERS``
  table (``sim``: ``SimProbeDriver`` with ``SimProbeParams``).

Keys under the root: publishes ``probe/scan`` (ProbeScan), subscribes ``sim/clock`` (Clock;
drivers that use the simulation clock), serves ``srv/probe/config`` (ProbeConfigRequest ->
ProbeConfigReply or ErrorReply), health ``@health/<name>``.

Publish modes. ``per_rotation`` (default): one ProbeScan per scan (a rotation of a rotating
probe, or a sweep), ``header.seq`` = scan index, ``header.stamp_ns`` = its last reading's
stamp. ``per_reading``: one ProbeScan of one reading per reading, as soon as that reading is
taken; ``header.seq = scan_index * R + reading_index`` with R the readings per scan (the
preset's ``scan.bearings``). A consumer rebuilds scans by grouping messages with equal
``seq // R`` and treats the message with ``seq % R == R - 1`` as completing its scan; a gap
in ``seq`` is a lost reading. Within one scan all readings carry the same acquisition
settings (a ProbeConfigRequest applies from the next scan on).

Import cost: the import path (``services.probe.cli`` and ``service``, ``drivers``) needs only
numpy, msgpack, yaml, zenoh (and pillow for maps); the sim driver imports the simulation in its
constructor. On the localiser host's full install, ``raspectloc_common.spectra`` imports
numba, which itself imports scipy.
"""
