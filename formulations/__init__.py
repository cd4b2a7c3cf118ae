"""Pluggable problem formulations, registered by name.

``REGISTRY`` maps a name to its class; it is published to :mod:`scp_dzone.registry` as the
entry point ``scp_dzone.formulations: builtin`` (pyproject), so that
``scp_dzone.Planner(scenario, formulation=NAME)`` finds it without the core importing this
layer. Add a formulation by deriving from :class:`~formulations.base.Formulation` and
decorating it with :func:`register`.
"""

from __future__ import annotations

from .base import Formulation

__all__ = ["REGISTRY", "Formulation", "register"]

REGISTRY: dict[str, type[Formulation]] = {}


def register(cls: type[Formulation]) -> type[Formulation]:
    """Class decorator: add ``cls`` to :data:`REGISTRY` under ``cls.name``."""
    if not cls.name or cls.name in REGISTRY:
        raise ValueError(f"formulation name {cls.name!r} is empty or taken")
    REGISTRY[cls.name] = cls
    return cls


from .paper_baseline import PaperBaseline  # noqa: E402

register(PaperBaseline)
from .reference_nlp import ReferenceNLP  # noqa: E402

register(ReferenceNLP)
from .exact_integral import ExactIntegral  # noqa: E402

register(ExactIntegral)
from .multi_step import MultiStep  # noqa: E402

register(MultiStep)
