"""The built-in studies by name.

Each study module defines its :class:`~scp_dzone.studies.study.Study` objects; this
module collects them (so no study module imports another, and the registry imports them
all). :func:`register` adds a study at run time.
"""

from __future__ import annotations

from .compare import FORMULATIONS, TRADEOFF
from .decentralised import STUDY as DECENTRALISED
from .paper import COMM, SENSING
from .performance import SCALING, SOLVERS
from .resilience import STUDY as RESILIENCE
from .risk_models import STUDY as RISK_MODELS
from .study import Study
from .tightness import STUDY as TIGHTNESS

__all__ = ["get_study", "register", "study_names"]

_REGISTRY: dict[str, Study] = {}


def register(study: Study) -> Study:
    """Add ``study`` under its name; returns it.

    Raises
    ------
    ValueError
        If the name is empty or taken.
    """
    if not study.name or study.name in _REGISTRY:
        raise ValueError(f"study name {study.name!r} is empty or taken")
    _REGISTRY[study.name] = study
    return study


for _study in (
    TIGHTNESS,
    SENSING,
    COMM,
    FORMULATIONS,
    TRADEOFF,
    SOLVERS,
    SCALING,
    RESILIENCE,
    RISK_MODELS,
    DECENTRALISED,
):
    register(_study)


def study_names() -> list[str]:
    """Registered study names, in registration order (the order of ``study list``)."""
    return list(_REGISTRY)


def get_study(name: str) -> Study:
    """The study registered as ``name``.

    Raises
    ------
    UnknownNameError
        If there is none.
    """
    from scp_dzone.errors import UnknownNameError

    if name not in _REGISTRY:
        raise UnknownNameError("study", name, list(_REGISTRY))
    return _REGISTRY[name]
