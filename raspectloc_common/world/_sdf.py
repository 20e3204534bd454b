"""SDF 1.6 world parsing: every collision geometry as a world-frame rigid transform and size.

``parse_sdf(path)`` (or ``parse_sdf_text(text, source)``) reads ``<world>``'s models (nested
models too), their links and the links' collisions, and returns an ``SdfWorld`` whose
``geometries`` are the boxes and cylinders with their world pose (4 x 4 homogeneous transform)
and size [m]. ``<pose>x y z roll pitch yaw</pose>`` with ``frame=''``, no ``frame`` or
``frame='world'`` (then the pose is in the world frame); poses compose world <- model <-
(nested model) <- link <- collision, R = Rz(yaw) Ry(pitch) Rx(roll) as SDF defines it.

``<world><state>`` (what Gazebo saved last) overrides: a state ``<model name=...><pose>`` and a
state ``<link name=...><pose>`` are world-frame poses and replace the ``<model>``/``<link>``
composition where present. A state ``<scale>`` sx sy sz multiplies the model's geometry the way
Gazebo classic's ``Model::SetScale`` -> ``Link::SetScale`` -> ``Shape::SetScale`` does: a box's
size component-wise in the box's own axes, a cylinder's radius by max(sx, sy) and its length by
sz. Gazebo's physics leaves link and collision offsets unscaled while gzclient's scaled scene
node moves them (what the user saw); we follow the picture (``scale_offsets=True``): a link's
offset in its model and a collision's offset in its link are multiplied by the scale (exact for
links not rotated in their model; for the CVSSP world every scaled model is one box at its
link's origin, so the choice changes nothing there). Nested models' scales multiply.

Skipped: mesh geometries (their files are usually elsewhere) are counted per top-level model;
planes (the ground) are ignored; other kinds (sphere, capsule, heightmap, ...) are counted as
``other``. Errors (not XML, no ``<world>``, a pose or size with the wrong count of numbers, a
non-positive size) are one ``MapError`` naming the file, line, element path and value.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree as ET
from xml.parsers import expat

import numpy as np

from raspectloc_common.errors import MapError

__all__ = ["Geometry", "SdfWorld", "parse_sdf", "parse_sdf_text", "pose_matrix"]


@dataclass(frozen=True)
class Geometry:
    """A box or cylinder collision placed in the world."""

    model: str
    """Top-level model name (what the mapping file matches)."""
    path: str
    """Element path, e.g. ``model 'a' / link 'b' / collision 'c'``."""
    kind: str
    """``"box"`` or ``"cylinder"`` (axis along the geometry's local z)."""
    pose: np.ndarray
    """World <- geometry transform, shape (4, 4)."""
    size: tuple[float, float, float]
    """Box: full size (x, y, z) [m]; cylinder: (radius, radius, length) [m], scale applied."""
    line: int = 0
    """Line of the ``<collision>`` element in the file (0: unknown)."""


@dataclass(frozen=True)
class SdfWorld:
    """What ``parse_sdf`` found: geometries and what was skipped."""

    source: str
    """The file (or the name given to ``parse_sdf_text``)."""
    models: tuple[str, ...]
    """Top-level model names in file order."""
    geometries: tuple[Geometry, ...]
    """Boxes and cylinders in file order."""
    meshes: dict[str, int] = field(default_factory=dict)
    """Skipped mesh geometries per top-level model."""
    other: dict[str, int] = field(default_factory=dict)
    """Skipped geometries of other kinds (sphere, capsule, ...) per top-level model."""
    planes: int = 0
    """Plane geometries ignored (the ground)."""

    @property
    def n_meshes(self) -> int:
        """Count of skipped meshes."""
        return sum(self.meshes.values())


def pose_matrix(values: tuple[float, ...] | np.ndarray) -> np.ndarray:
    """4 x 4 transform of an SDF pose (x, y, z, roll, pitch, yaw): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    x, y, z, r, p, w = (float(v) for v in values)
    cr, sr, cp, sp, cw, sw = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(w), np.sin(w)
    t = np.eye(4)
    t[:3, :3] = [
        [cw * cp, cw * sp * sr - sw * cr, cw * sp * cr + sw * sr],
        [sw * cp, sw * sp * sr + cw * cr, sw * sp * cr - cw * sr],
        [-sp, cp * sr, cp * cr],
    ]  # fmt: skip
    t[:3, 3] = (x, y, z)
    return t


def parse_sdf(path: str | Path, scale_offsets: bool = True) -> SdfWorld:
    """Parse the SDF world file ``path`` (see the module docstring)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise MapError(f"{path}: cannot read: {err.strerror or err}") from err
    return parse_sdf_text(data, str(path), scale_offsets)


def parse_sdf_text(text: str | bytes, source: str = "<sdf>", scale_offsets: bool = True) -> SdfWorld:
    """Parse SDF ``text``; ``source`` names it in errors."""
    root, lines = _parse_xml(text, source)
    world = root if root.tag == "world" else root.find("world")
    if world is None:
        raise MapError(f"{source}: no <world> element (root is <{root.tag}>)")
    p = _Parser(source, lines, scale_offsets)
    state = world.find("state")
    if state is not None:
        p.read_state(state, "")
    for model in world.findall("model"):
        name = model.get("name", "")
        p.models.append(name)
        p.model(model, name, name, np.eye(4), np.ones(3), f"model {name!r}")
    return SdfWorld(
        source, tuple(p.models), tuple(p.geometries), dict(p.meshes), dict(p.other), p.planes
    )


def _parse_xml(text: str | bytes, source: str) -> tuple[ET.Element, dict[int, int]]:
    """ElementTree root and {id(element): line}, via expat (ElementTree keeps no lines)."""
    builder = ET.TreeBuilder()
    lines: dict[int, int] = {}
    parser = expat.ParserCreate()
    parser.buffer_text = True

    def start(tag: str, attrs: dict[str, str]) -> None:
        lines[id(builder.start(tag, attrs))] = parser.CurrentLineNumber

    parser.StartElementHandler = start
    parser.EndElementHandler = builder.end
    parser.CharacterDataHandler = builder.data
    try:
        parser.Parse(text.encode() if isinstance(text, str) else text, True)
        root = builder.close()
    except expat.ExpatError as err:
        raise MapError(f"{source}: line {err.lineno}: not well-formed XML: {err}") from err
    except (AssertionError, IndexError) as err:  # pragma: no cover - builder left open
        raise MapError(f"{source}: not well-formed XML (empty document)") from err
    return root, lines


class _Parser:
    def __init__(self, source: str, lines: dict[int, int], scale_offsets: bool) -> None:
        self.source, self.lines, self.scale_offsets = source, lines, scale_offsets
        self.models: list[str] = []
        self.geometries: list[Geometry] = []
        self.meshes: Counter[str] = Counter()
        self.other: Counter[str] = Counter()
        self.planes = 0
        self.state_pose: dict[str, np.ndarray] = {}
        self.state_scale: dict[str, np.ndarray] = {}
        self.state_link: dict[tuple[str, str], np.ndarray] = {}

    def fail(self, el: ET.Element, where: str, what: str) -> MapError:
        line = self.lines.get(id(el))
        return MapError(f"{self.source}: {f'line {line}: ' if line else ''}{where}: {what}")

    def numbers(self, el: ET.Element, where: str, n: int) -> np.ndarray:
        text = (el.text or "").strip()
        try:
            vals = np.array([float(v) for v in text.split()], dtype=np.float64)
        except ValueError:
            vals = np.array([])
        if vals.size != n or not np.all(np.isfinite(vals)):
            raise self.fail(el, f"{where} / <{el.tag}>", f"expected {n} numbers, got {text!r}")
        return vals

    def pose(self, el: ET.Element, where: str) -> tuple[np.ndarray, bool]:
        """(transform, in world frame?) of ``el``'s ``<pose>`` child (identity when absent)."""
        pose = el.find("pose")
        if pose is None:
            return np.eye(4), False
        frame = pose.get("frame", pose.get("relative_to", ""))
        if frame not in ("", "world"):
            raise self.fail(pose, f"{where} / <pose>", f"frame {frame!r} is not supported ('' or 'world')")
        return pose_matrix(self.numbers(pose, where, 6)), frame == "world"

    def read_state(self, state: ET.Element, prefix: str) -> None:
        for m in state.findall("model"):
            name = prefix + m.get("name", "")
            where = f"state model {name!r}"
            if m.find("pose") is not None:
                self.state_pose[name] = self.pose(m, where)[0]
            if m.find("scale") is not None:
                scale = self.numbers(m.find("scale"), where, 3)
                if np.any(scale <= 0):
                    raise self.fail(m.find("scale"), f"{where} / <scale>", f"not positive: {scale.tolist()}")
                self.state_scale[name] = scale
            for link in m.findall("link"):
                if link.find("pose") is not None:
                    lw = f"{where} / link {link.get('name', '')!r}"
                    self.state_link[(name, link.get("name", ""))] = self.pose(link, lw)[0]
            self.read_state(m, name + "::")

    def model(
        self, el: ET.Element, top: str, scoped: str, parent: np.ndarray, scale: np.ndarray, where: str
    ) -> None:
        t, in_world = self.pose(el, where)
        t_model = self.state_pose.get(scoped, t if in_world else parent @ self._scaled(t, scale))
        scale = scale * self.state_scale.get(scoped, np.ones(3))
        for link in el.findall("link"):
            lname = link.get("name", "")
            lw = f"{where} / link {lname!r}"
            t_link = self.state_link.get((scoped, lname))
            if t_link is None:
                lt, lin_world = self.pose(link, lw)
                t_link = lt if lin_world else t_model @ self._scaled(lt, scale)
            for col in link.findall("collision"):
                self.collision(col, top, t_link, scale, f"{lw} / collision {col.get('name', '')!r}")
        for sub in el.findall("model"):
            sname = sub.get("name", "")
            self.model(sub, top, f"{scoped}::{sname}", t_model, scale, f"{where} / model {sname!r}")

    def _scaled(self, t: np.ndarray, scale: np.ndarray) -> np.ndarray:
        if not self.scale_offsets or np.all(scale == 1.0):
            return t
        out = t.copy()
        out[:3, 3] *= scale
        return out

    def collision(self, el: ET.Element, top: str, t_link: np.ndarray, scale: np.ndarray, where: str) -> None:
        ct, cin_world = self.pose(el, where)
        t = ct if cin_world else t_link @ self._scaled(ct, scale)
        geom = el.find("geometry")
        shapes = [] if geom is None else list(geom)
        if not shapes:
            raise self.fail(el, where, "no <geometry> shape")
        shape = shapes[0]
        line = self.lines.get(id(el), 0)
        gw = f"{where} / <{shape.tag}>"
        if shape.tag == "box":
            size_el = shape.find("size")
            if size_el is None:
                raise self.fail(shape, gw, "no <size>")
            size = self.numbers(size_el, gw, 3)
            if np.any(size <= 0):
                raise self.fail(size_el, f"{gw} / <size>", f"not positive: {size_el.text!r}")
            sx, sy, sz = (size * scale).tolist()
            self.geometries.append(Geometry(top, where, "box", t, (sx, sy, sz), line))
        elif shape.tag == "cylinder":
            vals = []
            for tag in ("radius", "length"):
                child = shape.find(tag)
                if child is None:
                    raise self.fail(shape, gw, f"no <{tag}>")
                v = float(self.numbers(child, gw, 1)[0])
                if v <= 0:
                    raise self.fail(child, f"{gw} / <{tag}>", f"not positive: {child.text!r}")
                vals.append(v)
            r = vals[0] * float(max(scale[0], scale[1]))
            self.geometries.append(Geometry(top, where, "cylinder", t, (r, r, vals[1] * float(scale[2])), line))
        elif shape.tag == "mesh":
            self.meshes[top] += 1
        elif shape.tag == "plane":
            self.planes += 1
        else:
            self.other[top] += 1
