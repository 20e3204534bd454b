"""The model-name -> material mapping file and its errors."""

from __future__ import annotations

import importlib.resources

import pytest

from raspectloc_common.errors import ConfigError, MapError
from raspectloc_common.world.mapping import (
    MappingRule,
    MaterialMapping,
    default_mapping_path,
    load_mapping,
    parse_mapping,
)

GOOD = """\
# comment
rules:
  - {pattern: "CVSSP", material: wall}
  - {pattern: "*ply*door*", material: door}
  - pattern: "metal_[dh]*"
    material: metal
  - {pattern: "*", material: misc}
ignore: ["ground_plane", "turtlebot3*"]
"""


def test_first_matching_rule_wins_and_ignore(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text(GOOD)
    m = load_mapping(path)
    assert m.source == str(path)
    assert [r.line for r in m.rules] == [3, 4, 5, 7]
    assert m.material_for("CVSSP") == "wall"
    assert m.material_for("basic_ply_door_2") == "door"
    assert m.material_for("metal_hinge") == "metal"
    assert m.material_for("metal_radiator") == "misc"  # 'r' is not in [dh]
    assert m.material_for("cvssp") == "misc"  # case-sensitive
    assert m.material_for("turtlebot3_burger") is None and m.is_ignored("ground_plane")


def test_no_rule_gives_unknown_and_empty_file():
    m = parse_mapping("rules:\n  - {pattern: a*, material: wall}\n")
    assert m.material_for("b") == "unknown"
    assert parse_mapping("") == MaterialMapping(source="<mapping>")
    assert parse_mapping("rules:\nignore:\n").rules == ()


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("rules: []\ncolours: {}\n", r"m\.yaml: line 2: unknown key 'colours'"),
        ("rules:\n  - {pattern: a, material: wall}\n  - {pattern: b, material: wall, colour: red}\n", r"m\.yaml: line 3: rule: unknown key 'colour'"),
        ("rules:\n  - {pattern: '', material: wall}\n", r"m\.yaml: line 2: pattern must be a non-empty string"),
        ("rules:\n  - {pattern: 5, material: wall}\n", r"m\.yaml: line 2: rule pattern: expected a string, got '5'"),
        ("rules:\n  - {pattern: [a], material: wall}\n", r"m\.yaml: line 2: rule pattern: expected a string"),
        ("rules:\n  - {pattern: a, material: wall}\n  - {pattern: 'door[12', material: door}\n", r"m\.yaml: line 3: pattern 'door\[12': unclosed '\['"),
        ("ignore:\n  - ok\n  - '[!'\n", r"m\.yaml: line 3: pattern '\[!': unclosed"),
        ("rules:\n  - {pattern: a}\n", r"line 2: rule: missing key 'material'"),
        ("rules:\n  - {pattern: a, material: ''}\n", r"line 2: rule 'a': material must be a non-empty string"),
        ("rules: {pattern: a}\n", r"line 1: rules: expected a list"),
        ("- a\n", r"line 1: the file: expected a mapping"),
        ("rules: [\n", r"m\.yaml: line \d+: invalid YAML"),
    ],
)
def test_errors_name_file_and_line(text, match):
    with pytest.raises(ConfigError, match=match):
        parse_mapping(text, "m.yaml")


def test_glob_with_closed_brackets_is_fine():
    m = parse_mapping("rules:\n  - {pattern: '[]a]x', material: wall}\n  - {pattern: '[!b]y', material: door}\n")
    assert m.material_for("]x") == "wall" and m.material_for("cy") == "door" and m.material_for("by") == "unknown"


def test_material_missing_from_map_names_file_and_line():
    m = parse_mapping("rules:\n  - {pattern: a, material: wall}\n  - {pattern: b, material: granite}\n", "m.yaml")
    m.check_materials(["wall", "granite"])
    with pytest.raises(MapError, match=r"m\.yaml: line 3: rule 'b': material 'granite' is not a material of the map"):
        m.check_materials(["wall"])
    parse_mapping("rules:\n  - {pattern: a, material: unknown}\n").check_materials(["wall"])


def test_dataclass_checks_patterns_built_in_code():
    with pytest.raises(ConfigError, match="unclosed"):
        MaterialMapping((MappingRule("a[", "wall", 4),), source="code")
    with pytest.raises(ConfigError, match="line 4: pattern must be a non-empty string"):
        MaterialMapping((MappingRule("", "wall", 4),))


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match=r"none\.yaml: cannot read"):
        load_mapping(tmp_path / "none.yaml")


def test_shipped_cvssp_mapping_is_package_data():
    res = importlib.resources.files("raspectloc_common.world.mappings") / "cvssp.yaml"
    assert res.is_file()
    m = load_mapping(default_mapping_path())
    assert m.material_for("CVSSP") == "wall"
    assert m.material_for("basic_ply_door_corrected_clone") == "door" and m.material_for("black_door_clone") == "door"
    assert m.material_for("metal_door_wide") == "metal" and m.material_for("window_rlab") == "window"
    assert m.material_for("oak_frame_0_clone") == "painted wood" and m.material_for("plastic_bin_0") == "plastic"
    assert m.material_for("turtlebot3_burger") is None


@pytest.mark.dataset
def test_shipped_mapping_names_every_model_of_the_cvssp_world(cvssp_dataset):
    from raspectloc_common.cvssp import LEGEND
    from raspectloc_common.world._sdf import parse_sdf

    m = load_mapping(default_mapping_path())
    m.check_materials([name for name, *_ in LEGEND])
    models = parse_sdf(cvssp_dataset / "gazebo" / "BA00_world.sdf").models
    unmapped = [n for n in models if m.material_for(n) == "unknown"]
    assert unmapped == []
    assert sorted(n for n in models if m.material_for(n) is None) == ["ground_plane", "turtlebot3_burger"]
