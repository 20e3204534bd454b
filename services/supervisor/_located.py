"""YAML with line numbers: parse a file into plain data plus the line of every key path.

``yaml.safe_load`` forgets where a value came from; validation errors must name the line. The
composed node tree keeps ``start_mark`` on every node, so we build the data from the same tree
and record, for each key path (a tuple of mapping keys and list indices), the 1-based line
where it starts. A duplicate key (which PyYAML silently lets win) is an error here.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from raspectloc_common import config
from raspectloc_common.config import KeyPath
from raspectloc_common.errors import ConfigError


def dotted(path: KeyPath) -> str:
    """``('services', 'probe', 'after', 0)`` -> ``'services.probe.after[0]'``."""
    return config.dotted(path) or "(top level)"


class Located:
    """Parsed YAML ``data`` and ``lines``: key path -> line (1-based) of the file ``path``."""

    def __init__(self, path: Path, data: Any, lines: Mapping[KeyPath, int]) -> None:
        self.path = path
        self.data = data
        self.lines = dict(lines)

    def line(self, path: KeyPath) -> int:
        """Line of ``path``, or of its nearest ancestor that is in the file (1 if none)."""
        for end in range(len(path), -1, -1):
            if path[:end] in self.lines:
                return self.lines[path[:end]]
        return 1

    def error(self, path: KeyPath, message: str) -> ConfigError:
        """A ConfigError ``FILE:LINE: key.path: message``."""
        text = f"{self.path}:{self.line(path)}: {dotted(path)}: {message}"
        return ConfigError(text, key_path=path, reason=message)


def load_located(path: str | Path) -> Located:
    """Parse ``path``; an unreadable file, bad YAML or a duplicate key is a ConfigError."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"{path}: cannot read: {err.strerror or err}") from err
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        data = loader.construct_document(node) if node is not None else None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"{mark.line + 1}:" if mark is not None else ""
        raise ConfigError(f"{path}:{where} invalid YAML: {err}") from err
    finally:
        loader.dispose()
    lines: dict[KeyPath, int] = {}
    if node is not None:
        _walk(node, (), lines, path)
    return Located(path, data, lines)


def _walk(node: yaml.Node, at: KeyPath, lines: dict[KeyPath, int], path: Path) -> None:
    lines.setdefault(at, node.start_mark.line + 1)
    if isinstance(node, yaml.MappingNode):
        seen: set[str] = set()
        for key_node, value_node in node.value:
            key = key_node.value if isinstance(key_node, yaml.ScalarNode) else repr(key_node)
            if key in seen:
                line = key_node.start_mark.line + 1
                raise ConfigError(f"{path}:{line}: {dotted(at + (key,))}: duplicate key")
            seen.add(key)
            lines[at + (key,)] = key_node.start_mark.line + 1
            _walk(value_node, at + (key,), lines, path)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            lines[at + (i,)] = item.start_mark.line + 1
            _walk(item, at + (i,), lines, path)
