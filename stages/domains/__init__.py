"""The domains ocrirl runs on, one folder each, and the registry every stage dispatches through.

`four_rooms` and `car_on_hill` are the paper's experiments; `imported.tabular` and
`imported.continuous` hold demonstrations a user imports (`ocrirl demos import`) with integer or
float-vector states; `envs` is the gymnasium glue. Each defines a `stages.domains.base.Domain`;
adding a domain is one folder and one entry in `DOMAINS`. No domain imports another.
"""

from __future__ import annotations

from stages.domains.base import Domain, EvaluateOptions, Figure
from stages.domains.car_on_hill.domain import CAR_ON_HILL
from stages.domains.four_rooms.domain import FOUR_ROOMS
from stages.domains.imported.continuous import CONTINUOUS
from stages.domains.imported.tabular import TABULAR

DOMAINS: dict[str, Domain] = {d.name: d for d in (FOUR_ROOMS, CAR_ON_HILL, TABULAR, CONTINUOUS)}


def domain_named(name: str) -> Domain:
    """The registered domain of that name; ValueError naming the known ones otherwise."""
    try:
        return DOMAINS[name]
    except KeyError:
        raise ValueError(f"unknown domain '{name}': ocrirl knows {', '.join(DOMAINS)}") from None


__all__ = ["DOMAINS", "Domain", "EvaluateOptions", "Figure", "domain_named"]
