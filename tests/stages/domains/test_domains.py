"""The domain registry: every domain the schema accepts is registered, and the command line and
the schemas dispatch through it rather than comparing domain names."""

from __future__ import annotations

import re
import typing
from pathlib import Path

import pytest

from schemas.models import TABULAR_DOMAINS, DemosParams
from stages.domains import DOMAINS, domain_named

ROOT = Path(__file__).resolve().parents[3]


def test_every_schema_domain_is_registered_with_its_kind():
    union = typing.get_args(typing.get_args(DemosParams)[0])
    names = {name for model in union for name in typing.get_args(model.model_fields["domain"].annotation)}
    assert names == set(DOMAINS)
    assert {name for name, d in DOMAINS.items() if d.tabular} == TABULAR_DOMAINS


def test_unknown_domain_names_the_known_ones():
    with pytest.raises(ValueError, match="ocrirl knows four-rooms, car-on-hill, tabular, continuous"):
        domain_named("grid")


@pytest.mark.parametrize("folder", ["ocrirl_cli", "schemas"])
def test_no_comparison_with_a_domain_name(folder):
    pattern = re.compile(r"""(==|!=)\s*["'](four-rooms|car-on-hill|tabular|four rooms)["']""")
    found = [
        f"{path.name}:{i}"
        for path in sorted((ROOT / folder).glob("*.py"))
        for i, line in enumerate(path.read_text().splitlines(), 1)
        if pattern.search(line)
    ]
    assert found == []
