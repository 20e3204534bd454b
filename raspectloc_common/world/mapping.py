"""Model name -> map material: the mapping file of ``raspectloc world import-gazebo``.

A Gazebo world carries no material labels; the authors' Raman plug-in reported the name of the
model a ray hit. The mapping file turns model names into the map's material names::

    # first matching rule wins; patterns are shell globs on the model name (fnmatch, case-sensitive)
    rules:
      - {pattern: "CVSSP", material: wall}
      - {pattern: "*ply*door*", material: door}
    ignore: ["ground_plane", "turtlebot3*"]   # models that are not part of the world

Top-level keys: ``rules`` (list of ``{pattern, material}``), ``ignore`` (list of patterns);
both optional. A model that matches an ``ignore`` pattern is left out; one that matches no rule
gets the material ``unknown`` (``raspectloc_common.world.UNKNOWN``). Errors (unknown key, a
pattern that is empty, not a string or an invalid glob such as an unclosed ``[``, and, when
checked against a map, a material the map lacks) name the file and the line of the entry.

``default_mapping_path()`` is the shipped mapping of the CVSSP world (``mappings/cvssp.yaml``).
"""

from __future__ import annotations

import importlib.resources
from collections.abc import Collection
from dataclasses import dataclass
from fnmatch import fnmatchcase
from pathlib import Path

import yaml

from raspectloc_common.errors import ConfigError, MapError

__all__ = ["MappingRule", "MaterialMapping", "default_mapping_path", "load_mapping", "parse_mapping"]

UNKNOWN = "unknown"  # same value as raspectloc_common.world._folder.UNKNOWN


@dataclass(frozen=True)
class MappingRule:
    """One ``{pattern, material}`` entry."""

    pattern: str
    """Shell glob on the model name (``fnmatch.fnmatchcase``: case-sensitive)."""
    material: str
    """The map's material name the matching models get."""
    line: int = 0
    """Line of the entry in its file (0: built in code)."""


@dataclass(frozen=True)
class MaterialMapping:
    """Ordered rules (first match wins) and ignore patterns."""

    rules: tuple[MappingRule, ...] = ()
    """Rules in file order."""
    ignore: tuple[tuple[str, int], ...] = ()
    """(pattern, line) of models that are not part of the world."""
    source: str = "<mapping>"
    """The file the mapping came from (named in errors)."""

    def __post_init__(self) -> None:
        for rule in self.rules:
            _check_pattern(rule.pattern, self.source, rule.line)
            if not isinstance(rule.material, str) or not rule.material:
                raise ConfigError(f"{self.source}: {_at(rule.line)}material must be a non-empty string, got {rule.material!r}")
        for pattern, line in self.ignore:
            _check_pattern(pattern, self.source, line)

    def is_ignored(self, model: str) -> bool:
        """True when ``model`` matches an ``ignore`` pattern."""
        return any(fnmatchcase(model, p) for p, _ in self.ignore)

    def material_for(self, model: str) -> str | None:
        """Material name of ``model``: None if ignored, ``"unknown"`` if no rule matches."""
        if self.is_ignored(model):
            return None
        for rule in self.rules:
            if fnmatchcase(model, rule.pattern):
                return rule.material
        return UNKNOWN

    def check_materials(self, names: Collection[str]) -> None:
        """``MapError`` naming the file and line of the first rule whose material is not in ``names``."""
        for rule in self.rules:
            if rule.material not in names and rule.material != UNKNOWN:
                raise MapError(
                    f"{self.source}: {_at(rule.line)}rule {rule.pattern!r}: material {rule.material!r} "
                    f"is not a material of the map (map has: {', '.join(names)})"
                )


def default_mapping_path() -> Path:
    """The shipped mapping of the CVSSP Gazebo world (package data)."""
    return Path(str(importlib.resources.files("raspectloc_common.world.mappings") / "cvssp.yaml"))


def load_mapping(path: str | Path) -> MaterialMapping:
    """Read mapping file ``path`` (see the module docstring); errors name the file and line."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"{path}: cannot read: {err.strerror or err}") from err
    return parse_mapping(text, str(path))


def parse_mapping(text: str, source: str = "<mapping>") -> MaterialMapping:
    """Parse mapping YAML ``text``; ``source`` names it in errors."""
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        raise ConfigError(f"{source}: {_at(mark.line + 1 if mark else 0)}invalid YAML: {err}") from err
    if root is None:
        return MaterialMapping(source=source)
    top = _mapping_node(root, source, "the file")
    rules: list[MappingRule] = []
    ignore: list[tuple[str, int]] = []
    for key, value in top:
        if key == "rules":
            for item in _sequence_node(value, source, "rules"):
                rules.append(_rule(item, source))
        elif key == "ignore":
            for item in _sequence_node(value, source, "ignore"):
                ignore.append((_pattern(item, source, "ignore"), _line(item)))
        else:
            raise ConfigError(f"{source}: {_at(_line(value))}unknown key {key!r} (known: ignore, rules)")
    return MaterialMapping(tuple(rules), tuple(ignore), source)


def _rule(node: yaml.Node, source: str) -> MappingRule:
    line = _line(node)
    fields = dict(_mapping_node(node, source, "a rule"))
    unknown = sorted(set(fields) - {"pattern", "material"})
    if unknown:
        raise ConfigError(f"{source}: {_at(line)}rule: unknown key {unknown[0]!r} (known: material, pattern)")
    for need in ("pattern", "material"):
        if need not in fields:
            raise ConfigError(f"{source}: {_at(line)}rule: missing key {need!r}")
    pattern = _pattern(fields["pattern"], source, "rule pattern")
    mat = fields["material"]
    if not isinstance(mat, yaml.ScalarNode) or mat.tag != "tag:yaml.org,2002:str" or not mat.value:
        raise ConfigError(f"{source}: {_at(_line(mat))}rule {pattern!r}: material must be a non-empty string")
    return MappingRule(pattern, mat.value, line)


def _pattern(node: yaml.Node, source: str, what: str) -> str:
    if not isinstance(node, yaml.ScalarNode) or node.tag != "tag:yaml.org,2002:str":
        shown = node.value if isinstance(node, yaml.ScalarNode) else type(node).__name__
        raise ConfigError(f"{source}: {_at(_line(node))}{what}: expected a string, got {shown!r}")
    _check_pattern(node.value, source, _line(node))
    return node.value


def _check_pattern(pattern: object, source: str, line: int) -> None:
    """Empty, non-string and unclosed-'[' globs (fnmatch would take '[' literally) are errors."""
    if not isinstance(pattern, str) or not pattern:
        raise ConfigError(f"{source}: {_at(line)}pattern must be a non-empty string, got {pattern!r}")
    i, n = 0, len(pattern)
    while i < n:
        if pattern[i] == "[":
            j = i + 1
            if j < n and pattern[j] == "!":
                j += 1
            if j < n and pattern[j] == "]":
                j += 1
            while j < n and pattern[j] != "]":
                j += 1
            if j >= n:
                raise ConfigError(f"{source}: {_at(line)}pattern {pattern!r}: unclosed '[' at character {i + 1}")
            i = j
        i += 1


def _mapping_node(node: yaml.Node, source: str, what: str) -> list[tuple[str, yaml.Node]]:
    if not isinstance(node, yaml.MappingNode):
        raise ConfigError(f"{source}: {_at(_line(node))}{what}: expected a mapping")
    out = []
    for k, v in node.value:
        if not isinstance(k, yaml.ScalarNode):
            raise ConfigError(f"{source}: {_at(_line(k))}{what}: keys must be strings")
        out.append((k.value, v))
    return out


def _sequence_node(node: yaml.Node, source: str, what: str) -> list[yaml.Node]:
    if isinstance(node, yaml.ScalarNode) and node.tag == "tag:yaml.org,2002:null":
        return []
    if not isinstance(node, yaml.SequenceNode):
        raise ConfigError(f"{source}: {_at(_line(node))}{what}: expected a list")
    return list(node.value)


def _line(node: yaml.Node) -> int:
    return node.start_mark.line + 1


def _at(line: int) -> str:
    return f"line {line}: " if line else ""
