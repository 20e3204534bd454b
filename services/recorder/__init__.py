"""The recorder service: bus traffic to MCAP recordings.

Members:
- ``service``: ``RecorderParams`` (the ``recorder`` config section), the ``Recorder`` queue
  between Zenoh callbacks and the writer thread, ``run_recorder(params, bus_config, name, stop)``.
- ``cli``: ``raspectloc record OUT.mcap ...`` and ``raspectloc recorder --config FILE --name N``
  (one module, registered under both names).

Keys read: the configured key expressions under the root (default ``**``). Keys written: none
(only the health token ``@health/<name>``). File format: see ``raspectloc_common.recording``.
"""
