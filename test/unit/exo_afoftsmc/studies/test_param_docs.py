"""docs/parameters.md is generated from the parameter tables and must be current."""
from pathlib import Path

from exo_afoftsmc.studies.param_docs import render

DOC = Path(__file__).resolve().parents[4] / "docs" / "parameters.md"


def test_parameter_doc_is_current():
    assert DOC.read_text() == render(), "run: python -m exo_afoftsmc.studies.param_docs"


def test_every_parameter_is_documented_with_a_description():
    text = render()
    from exo_afoftsmc.studies.param_docs import NODES
    for _, _, specs in NODES:
        for spec in specs:
            assert f"`{spec.name}`" in text
            assert spec.description.strip()
