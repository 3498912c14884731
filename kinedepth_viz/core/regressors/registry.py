"""All regressor families by name: ``REGRESSORS`` and ``get_regressor``."""

from __future__ import annotations

from .base import Regressor
from .linear import LinearRegressor, LogRegressor, Poly2Regressor
from .nonlinear import GaussianRegressor, InverseAffineRegressor, PowerRegressor, RationalRegressor

REGRESSORS: dict[str, Regressor] = {
    reg.name: reg
    for reg in (
        Poly2Regressor(),
        LinearRegressor(),
        PowerRegressor(),
        RationalRegressor(),
        LogRegressor(),
        GaussianRegressor(),
        InverseAffineRegressor(),
    )
}
"""All regressor families by name (instances are stateless and shared)."""


def get_regressor(name: str | Regressor) -> Regressor:
    """The regressor family called ``name`` (a ``Regressor`` passes through).

    Raises:
        ValueError: unknown name; the message lists the valid ones.
    """
    if isinstance(name, Regressor):
        return name
    try:
        return REGRESSORS[name]
    except KeyError:
        raise ValueError(f"unknown regressor {name!r}; valid: {', '.join(REGRESSORS)}") from None
