"""RaSpectLoc shared library.

Members:
- ``errors``: the exception hierarchy (``RaSpectLocError`` and its area subclasses).
- ``config``: YAML loading and strict mapping of dictionaries onto frozen parameter dataclasses.
- ``geometry``: SE(2) pose algebra on arrays of poses.
- ``spectra``: spectral axis, resampling, baseline removal, despiking, normalisation, the
  preprocessing pipeline.
- ``similarity``: the five spectral similarity functions (SAM, KL, Wasserstein-1, Mod.L2, SLK),
  one-vs-many.
- ``material_map``: occupancy grid + material per cell + spectra library, distance fields,
  ray casting; ``cvssp`` imports the paper's dataset; ``hotel`` generates the embedded map.
- ``trajectory`` / ``metrics``: TUM trajectories, association, ATE and RPE.
- ``embedded``: the deployments and the hotel map shipped as package data (links to the
  repository's ``deploy/`` and ``maps/hotel``), and how a path or name resolves to them.

No service logic and no Zenoh here (only ``bus`` imports zenoh).
"""

__version__ = "0.1.0"
