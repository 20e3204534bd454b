"""The viewer service (``raspectloc viewer``): bus traffic logged to rerun (.rrd or live).

- ``service``: ``ViewerParams``, ``Viewer`` (what is logged where) and ``run_viewer``.
- ``cli``: ``add_arguments`` / ``run`` for the ``raspectloc`` dispatcher.
"""
