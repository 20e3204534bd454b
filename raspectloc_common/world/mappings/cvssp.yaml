# Model name -> map material for the authors' Gazebo world of the CVSSP floor
# (../shared/datasets/cvssp-ba00/gazebo/BA00_world.sdf), for `raspectloc world import-gazebo`.
# The first matching rule wins; patterns are shell globs on the top-level model name
# (fnmatch, case-sensitive). A model that matches no rule becomes `unknown`.
# Every model name in BA00_world.sdf (126 models) is covered by one rule or one ignore entry.
rules:
  # The building (552 links, walls, door leaves and stairs of the CAD export): the authors'
  # logical camera reported every hit on it as one name, "CVSSP", which their plug-in treated
  # as wall.
  - {pattern: "CVSSP", material: wall}
  # Plywood door leaves: Basic_ply_door, basic_ply_door_corrected*, _smaller, _wider, _stairs.
  - {pattern: "[Bb]asic_ply_door*", material: door}
  # Black-painted door leaves (models/black_door*; none placed in BA00_world.sdf, kept for
  # worlds made from the same model set).
  - {pattern: "black_door*", material: door}
  # Everything named metal: metal_door*, metal_door_wide*, metal_hinge*, metal_radiator,
  # metal_extinguisher*, metal_AirconditionerB* (their names are their material).
  - {pattern: "metal_*", material: metal}
  # Glazing: window_0* clones and window_rlab.
  - {pattern: "window*", material: window}
  # Oak door frames (oak_frame_0*): varnished wood, the map's painted wood.
  - {pattern: "oak_frame*", material: painted wood}
  # Oak and plywood bookshelves.
  - {pattern: "bookshelf_*", material: painted wood}
  # Wooden wall cabinets (Wall_Cabinet_15x30*).
  - {pattern: "Wall_Cabinet*", material: painted wood}
  # Plywood tables, desks and the boxes under them (ply_wood_q_table*, ply_wood_double_table*,
  # ply_wood_desk, ply_wood_under_box*).
  - {pattern: "ply_wood_*", material: painted wood}
  # Plywood benches (wood_ply_work_bench, wood_ply_SH) and wood_work_bench.
  - {pattern: "wood_ply_*", material: painted wood}
  - {pattern: "wood_work_bench*", material: painted wood}
  # Plastic boxes and bins (plastic_box*, plastic_bin*).
  - {pattern: "plastic_*", material: plastic}
ignore:
  - "ground_plane"   # the floor: a plane, below any slice
  - "turtlebot3*"    # the simulated robot itself, not part of the building
