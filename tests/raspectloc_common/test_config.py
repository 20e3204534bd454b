"""config.from_mapping: the key path and bare reason of its errors (the text is unchanged)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import pytest

from raspectloc_common.config import from_mapping, key_error
from raspectloc_common.errors import ConfigError


@dataclass(frozen=True)
class Inner:
    count: int = 1
    names: tuple[str, ...] = ()
    KEY_ALIASES = MappingProxyType({"number": "count"})

    def __post_init__(self) -> None:
        if self.count < 0:
            raise key_error(("count",), f"expected an integer >= 0, got {self.count}")


@dataclass(frozen=True)
class Outer:
    inner: Inner = field(default_factory=Inner)
    by_name: Mapping[str, Inner] | None = None
    either: Mapping[str, Inner] | tuple[str, ...] | None = None
    scale: float = 1.0

    def __post_init__(self) -> None:
        if self.scale <= 0:
            raise ValueError(f"scale must be > 0, got {self.scale}")


@pytest.mark.parametrize(
    ("data", "text", "key_path", "reason"),
    [
        ({"colour": 1}, "x.yaml: unknown key 'colour' (known: by_name, either, inner, scale)",
         ("colour",), "unknown key (known: by_name, either, inner, scale)"),
        ({"inner": {"names": ["a", 2]}}, "x.yaml.inner.names[1]: expected a string, got 2",
         ("inner", "names", 1), "expected a string, got 2"),
        ({"inner": {"count": -1}}, "x.yaml.inner: count: expected an integer >= 0, got -1",
         ("inner", "count"), "expected an integer >= 0, got -1"),
        ({"inner": {"number": -1}}, "x.yaml.inner: count: expected an integer >= 0, got -1",
         ("inner", "number"), "expected an integer >= 0, got -1"),  # the key as written
        ({"inner": {"number": 1, "count": 2}},
         "x.yaml.inner.number: give 'count' or its older name 'number', not both",
         ("inner", "number"), "give 'count' or its older name 'number', not both"),
        ({"by_name": {"a": {"count": "x"}}}, "x.yaml.by_name.a.count: expected an integer, got 'x'",
         ("by_name", "a", "count"), "expected an integer, got 'x'"),
        ({"either": ["a", 3]}, "x.yaml.either[1]: expected a string, got 3",
         ("either", 1), "expected a string, got 3"),  # the alternative that got furthest
        ({"either": {"a": {"bad": 1}}}, "x.yaml.either.a: unknown key 'bad' (known: count, names, number)",
         ("either", "a", "bad"), "unknown key (known: count, names, number)"),
        ({"scale": 0}, "x.yaml: scale must be > 0, got 0.0", (), "scale must be > 0, got 0.0"),
    ],
)  # fmt: skip
def test_errors_carry_the_key_path_and_reason(data, text, key_path, reason) -> None:
    with pytest.raises(ConfigError) as info:
        from_mapping(Outer, data, "x.yaml")
    assert (str(info.value), info.value.key_path, info.value.reason) == (text, key_path, reason)


def test_aliases_and_typed_mappings_are_read() -> None:
    got = from_mapping(Outer, {"inner": {"number": 4}, "by_name": {"a": None}, "either": ["b"]})
    assert got == Outer(inner=Inner(count=4), by_name={"a": Inner()}, either=("b",))


def test_a_plain_config_error_has_no_key_path() -> None:
    err = ConfigError("a.yaml: something")
    assert (err.key_path, err.reason, str(err)) == ((), "a.yaml: something", "a.yaml: something")
