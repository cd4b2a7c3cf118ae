"""Pluggable problem formulations, registered by name.

``REGISTRY`` maps a name to its class; it is published to :mod:`scp_dzone.problem.registry` as the
entry point ``scp_dzone.formulations: builtin`` (pyproject), so that
``scp_dzone.Planner(scenario, formulation=NAME)`` finds it without the core importing this
layer. Every entry is a :class:`scp_dzone.problem.formulation.Formulation` (``reference-nlp``
too: its engine is IPOPT instead of SCP). Add one by deriving from that class and calling
:func:`register` (also at run time: the registry is read on every lookup).
"""

from __future__ import annotations

from scp_dzone.problem.formulation import Formulation

__all__ = ["REGISTRY", "Formulation", "register"]

#: The built-in formulations by name (published as the ``builtin`` entry point).
REGISTRY: dict[str, type] = {}


def register(cls: type) -> type:
    """Add ``cls`` to :data:`REGISTRY` under ``cls.name`` (usable as a class decorator)."""
    if not getattr(cls, "name", "") or cls.name in REGISTRY:
        raise ValueError(f"formulation name {getattr(cls, 'name', '')!r} is empty or taken")
    REGISTRY[cls.name] = cls
    return cls


from .bonferroni import Bonferroni  # noqa: E402
from .cantelli import Cantelli  # noqa: E402
from .decentralised import Decentralised  # noqa: E402
from .deterministic import Deterministic  # noqa: E402
from .exact_integral import ExactIntegral  # noqa: E402
from .multi_step import MultiStep  # noqa: E402
from .paper_baseline import PaperBaseline  # noqa: E402
from .reference_nlp import ReferenceNLP  # noqa: E402
from .risk_neutral import RiskNeutral  # noqa: E402

for _cls in (
    PaperBaseline,
    ReferenceNLP,
    ExactIntegral,
    MultiStep,
    RiskNeutral,
    Deterministic,
    Cantelli,
    Bonferroni,
    Decentralised,
):
    register(_cls)
