"""docs/parameters.md is generated from the parameter classes and must be current."""

from pathlib import Path

from raspectloc_common.paramdoc import COMPONENTS, document, field_docs

REPO = Path(__file__).resolve().parents[2]


def test_committed_parameter_tables_are_current():
    committed = (REPO / "docs" / "parameters.md").read_text()
    assert committed == document(), (
        "regenerate: python -m raspectloc_common.paramdoc > docs/parameters.md"
    )


def test_every_field_is_documented():
    import importlib

    missing = [
        f"{name}.{field}"
        for module, name in COMPONENTS
        for field, doc in field_docs(getattr(importlib.import_module(module), name)).items()
        if not doc
    ]
    assert not missing, f"fields without a one-line doc: {missing}"
