"""Simulated worlds: what the simulator casts rays in, kept apart from the filter's map.

A world is a material-map folder (``MaterialMap.load`` reads it, so ``raspectloc map show`` and
``map query`` work on it) plus ``world.yaml``, which says where it came from (the Gazebo import's
registration and summary, or the perturbation's seed and counts). Its materials carry the map's
names, so a reading's true material can be compared with what the filter believes; a material
the map does not have is named ``unknown``. Nothing in this package is imported by the filter
(``raspectloc_common.mcl``), and nothing here imports the filter.

Members:
- ``gazebo``: ``import_gazebo(sdf, out, map, ...)``: an SDF 1.6 world cut at the probe's height,
  mapped to the map's materials (``mapping``), registered to the map (``registration``).
- ``perturb``: ``perturb_world(map, params, rng)``: a world made from a map by what a real
  building changes (mislabelled wall segments, doors, moved furniture, new objects, wall offsets).
- ``diff``: ``diff_world(world, map, ...)``: cells only in one, labelled differently, and the
  first-hit material agreement along a tour.
"""
