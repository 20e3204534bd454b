"""SDF parsing: pose composition, <state> overrides and scales, skipped shapes, errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from raspectloc_common.errors import MapError
from raspectloc_common.world._sdf import parse_sdf, parse_sdf_text, pose_matrix


def _ref(pose):
    t = np.eye(4)
    t[:3, :3] = Rotation.from_euler("xyz", pose[3:]).as_matrix()  # extrinsic: Rz Ry Rx
    t[:3, 3] = pose[:3]
    return t


def _p(v):
    return " ".join(str(x) for x in v)


M, N, L, C = (1.0, 2.0, 0.5, 0.3, -0.2, 0.9), (0.4, -0.3, 0.1, -0.5, 0.25, 0.7), (0.2, 0.1, 0.3, 0.1, 0.4, -1.2), (-0.1, 0.05, 0.6, 0.8, -0.3, 0.2)  # fmt: skip

NESTED = f"""<sdf version='1.6'><world name='w'>
  <model name='outer'><pose frame=''>{_p(M)}</pose>
    <model name='inner'><pose>{_p(N)}</pose>
      <link name='l'><pose frame=''>{_p(L)}</pose>
        <collision name='c'><pose>{_p(C)}</pose><geometry><box><size>1 2 3</size></box></geometry></collision>
      </link>
    </model>
  </model>
</world></sdf>"""


def test_pose_matrix_matches_scipy_extrinsic_xyz():
    rng = np.random.default_rng(1)
    for _ in range(20):
        pose = np.concatenate([rng.normal(size=3), rng.uniform(-np.pi, np.pi, 3)])
        np.testing.assert_allclose(pose_matrix(pose), _ref(pose), atol=1e-12)


def test_nested_model_link_collision_compose_as_full_3d_transforms():
    w = parse_sdf_text(NESTED, "nested.sdf")
    assert w.models == ("outer",)
    (g,) = w.geometries
    assert g.model == "outer" and g.kind == "box" and g.size == (1.0, 2.0, 3.0)
    assert g.path == "model 'outer' / model 'inner' / link 'l' / collision 'c'"
    np.testing.assert_allclose(g.pose, _ref(M) @ _ref(N) @ _ref(L) @ _ref(C), atol=1e-12)
    assert g.line == 5


def test_world_frame_pose_is_absolute():
    text = NESTED.replace("<pose>" + _p(C), "<pose frame='world'>" + _p(C))
    (g,) = parse_sdf_text(text).geometries
    np.testing.assert_allclose(g.pose, _ref(C), atol=1e-12)


STATE = """<sdf version='1.6'><world name='w'>
  <model name='box'><pose>9 9 9 0 0 0</pose>
    <link name='l'><pose>0.5 0 0 0 0 0</pose>
      <collision name='c'><pose>0 0.2 0.1 0 0 0</pose><geometry><box><size>1 2 3</size></box></geometry></collision>
      <collision name='cyl'><geometry><cylinder><radius>0.1</radius><length>2</length></cylinder></geometry></collision>
    </link>
  </model>
  <state world_name='w'>
    <model name='box'><pose frame=''>1 2 0 0 0 1.5708</pose><scale>2 3 0.5</scale>
      <link name='other'><pose>7 7 7 0 0 0</pose></link>
    </model>
  </state>
</world></sdf>"""


def test_state_pose_overrides_model_and_scale_multiplies_sizes_and_offsets():
    w = parse_sdf_text(STATE)
    box, cyl = w.geometries
    assert box.size == pytest.approx((2.0, 6.0, 1.5))
    # link offset (0.5, 0, 0) and collision offset (0, 0.2, 0.1) are scaled by (2, 3, 0.5)
    expected = _ref((1, 2, 0, 0, 0, 1.5708)) @ _ref((1.0, 0, 0, 0, 0, 0)) @ _ref((0, 0.6, 0.05, 0, 0, 0))
    np.testing.assert_allclose(box.pose, expected, atol=1e-12)
    # cylinder: radius by max(sx, sy) = 3, length by sz = 0.5 (Gazebo classic CylinderShape)
    assert cyl.kind == "cylinder" and cyl.size == pytest.approx((0.3, 0.3, 1.0))
    unscaled = parse_sdf_text(STATE, scale_offsets=False).geometries[0]
    assert unscaled.size == box.size
    np.testing.assert_allclose(unscaled.pose[:3, 3], expected[:3, :3] @ [0, 0.2, 0.1] + _ref((1, 2, 0, 0, 0, 1.5708))[:3, :3] @ [0.5, 0, 0] + [1, 2, 0], atol=1e-9)


def test_state_link_pose_is_world_frame():
    text = STATE.replace("<link name='other'>", "<link name='l'>")
    box = parse_sdf_text(text).geometries[0]
    np.testing.assert_allclose(box.pose, _ref((7, 7, 7, 0, 0, 0)) @ _ref((0, 0.6, 0.05, 0, 0, 0)), atol=1e-12)


def test_meshes_planes_and_other_shapes_are_skipped_and_counted():
    text = """<sdf version='1.6'><world name='w'>
      <model name='ground'><link name='l'><collision name='c'><geometry><plane><normal>0 0 1</normal></plane></geometry></collision></link></model>
      <model name='chair'><link name='l'>
        <collision name='a'><geometry><mesh><uri>model://chair/a.dae</uri></mesh></geometry></collision>
        <collision name='b'><geometry><mesh><uri>model://chair/b.dae</uri></mesh></geometry></collision>
        <collision name='s'><geometry><sphere><radius>1</radius></sphere></geometry></collision>
      </link></model>
    </world></sdf>"""
    w = parse_sdf_text(text)
    assert w.geometries == () and w.meshes == {"chair": 2} and w.n_meshes == 2
    assert w.other == {"chair": 1} and w.planes == 1 and w.models == ("ground", "chair")


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("<sdf><world>", r"bad\.sdf: line 1: not well-formed XML"),
        ("<sdf version='1.6'><model name='m'/></sdf>", r"bad\.sdf: no <world> element"),
        (NESTED.replace(_p(C), "1 2 3 4 5"), r"line 5: model 'outer' / model 'inner' / link 'l' / collision 'c' / <pose>: expected 6 numbers, got '1 2 3 4 5'"),
        (NESTED.replace("1 2 3</size>", "1 2</size>"), r"line 5: .*collision 'c' / <box> / <size>: expected 3 numbers, got '1 2'"),
        (NESTED.replace("1 2 3</size>", "1 -2 3</size>"), r"collision 'c' / <box> / <size>: not positive: '1 -2 3'"),
        (NESTED.replace("1 2 3</size>", "1 x 3</size>"), r"expected 3 numbers, got '1 x 3'"),
        (NESTED.replace("<pose>" + _p(N), "<pose frame='inner'>" + _p(N)), r"model 'inner' / <pose>: frame 'inner' is not supported"),
        (STATE.replace("2 3 0.5", "2 0 0.5"), r"state model 'box' / <scale>: not positive"),
        (NESTED.replace("<geometry><box><size>1 2 3</size></box></geometry>", ""), r"collision 'c': no <geometry> shape"),
    ],
)
def test_malformed_sdf_is_one_map_error_naming_file_path_and_value(text, match):
    with pytest.raises(MapError, match=match):
        parse_sdf_text(text, "bad.sdf")


def test_missing_file(tmp_path):
    with pytest.raises(MapError, match=r"nope\.sdf: cannot read"):
        parse_sdf(tmp_path / "nope.sdf")


@pytest.mark.dataset
def test_cvssp_world(cvssp_dataset):
    w = parse_sdf(cvssp_dataset / "gazebo" / "BA00_world.sdf")
    assert len(w.models) == 126 and "CVSSP" in w.models
    kinds = [g.kind for g in w.geometries]
    assert kinds.count("cylinder") == 4 and w.n_meshes == 19 and w.planes == 1
    (rad,) = [g for g in w.geometries if g.model == "metal_radiator"]
    # state pose (40.2852, 27.4289) and state scale (0.003051, 1, 0.668502) applied
    np.testing.assert_allclose(rad.pose[:2, 3], [40.2852, 27.4289])
    assert rad.size == pytest.approx((1.72349e6 * 0.003051, 1.0, 3.34727 * 0.668502))
