"""Material parameters of the soft finger and their conversion to the FEM energy.

The finger uses the corotated linear elastic energy (the "corotational FEM" of
SOFA's ``TetrahedronFEMForceField``), per unit rest volume::

    psi(F) = mu * ||F - R||_F^2 + lam / 2 * tr(R^T F - I)^2,    F = R S (polar)

with first Piola-Kirchhoff stress ``P = 2 mu (F - R) + lam tr(R^T F - I) R``.
Linearised at the rest shape it is exactly small-strain linear elasticity with
the Lame parameters, so Young's modulus and the Poisson ratio convert with the
textbook formulas (no reparametrisation, unlike stable Neo-Hookean, whose
Smith et al. 2018 form needs ``mu' = 4/3 mu`` and ``lam' = lam + 5/6 mu``)::

    mu  = E / (2 (1 + nu))
    lam = E nu / ((1 + nu) (1 - 2 nu))

Damping is Rayleigh damping, ``D = alpha M + beta K``, as in SOFA's
``EulerImplicitSolver`` (``rayleighMass`` = alpha [1/s], ``rayleighStiffness``
= beta [s]), with ``K`` the corotated stiffness at the current rotation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["MAX_POISSON_RATIO", "MIN_POISSON_RATIO", "Material", "lame_parameters"]

#: The corotated energy needs ``lam`` finite and ``mu > 0``; above 0.495 the
#: volumetric term makes linear tetrahedra lock and the solver stiff.
MAX_POISSON_RATIO = 0.495
#: Negative Poisson ratios down to this bound keep ``lam > -2/3 mu`` (a
#: positive-definite elasticity tensor) with margin.
MIN_POISSON_RATIO = -0.9


def lame_parameters(youngs_modulus: float, poisson_ratio: float) -> tuple[float, float]:
    """Return the Lame parameters ``(mu, lam)`` in Pa of an isotropic material.

    ``youngs_modulus`` in Pa (> 0), ``poisson_ratio`` in
    [``MIN_POISSON_RATIO``, ``MAX_POISSON_RATIO``].
    """
    _check_elasticity(youngs_modulus, poisson_ratio)
    mu = youngs_modulus / (2.0 * (1.0 + poisson_ratio))
    lam = youngs_modulus * poisson_ratio / ((1.0 + poisson_ratio) * (1.0 - 2.0 * poisson_ratio))
    return mu, lam


def _check_elasticity(youngs_modulus: float, poisson_ratio: float) -> None:
    if not isinstance(youngs_modulus, (int, float)) or isinstance(youngs_modulus, bool):
        raise TypeError(f"youngs_modulus must be a real number, got {type(youngs_modulus)!r}")
    if not isinstance(poisson_ratio, (int, float)) or isinstance(poisson_ratio, bool):
        raise TypeError(f"poisson_ratio must be a real number, got {type(poisson_ratio)!r}")
    if not math.isfinite(youngs_modulus) or youngs_modulus <= 0.0:
        raise ValueError(f"youngs_modulus must be finite and > 0 Pa, got {youngs_modulus!r}")
    if not math.isfinite(poisson_ratio) or not (
        MIN_POISSON_RATIO <= poisson_ratio <= MAX_POISSON_RATIO
    ):
        raise ValueError(
            f"poisson_ratio must be in [{MIN_POISSON_RATIO}, {MAX_POISSON_RATIO}], "
            f"got {poisson_ratio!r}"
        )


@dataclass(frozen=True)
class Material:
    """An isotropic, homogeneous, Rayleigh-damped hyperelastic material (SI units).

    Defaults follow the SOFA cable finger the datasets imitate: silicone-like
    density and SOFA's usual Rayleigh coefficients (0.1, 0.1).
    """

    youngs_modulus: float
    """Young's modulus E [Pa], > 0."""
    poisson_ratio: float
    """Poisson ratio nu, in [MIN_POISSON_RATIO, MAX_POISSON_RATIO]."""
    density: float = 1070.0
    """Mass density [kg/m^3], > 0."""
    rayleigh_mass: float = 0.1
    """Rayleigh mass-damping coefficient alpha [1/s], >= 0."""
    rayleigh_stiffness: float = 0.1
    """Rayleigh stiffness-damping coefficient beta [s], >= 0."""

    def __post_init__(self) -> None:
        _check_elasticity(self.youngs_modulus, self.poisson_ratio)
        for name, low, strict in (
            ("density", 0.0, True),
            ("rayleigh_mass", 0.0, False),
            ("rayleigh_stiffness", 0.0, False),
        ):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise TypeError(f"{name} must be a real number, got {type(value)!r}")
            bad = (value <= low) if strict else (value < low)
            if not math.isfinite(value) or bad:
                op = ">" if strict else ">="
                raise ValueError(f"{name} must be finite and {op} {low}, got {value!r}")

    @property
    def lame(self) -> tuple[float, float]:
        """The Lame parameters ``(mu, lam)`` [Pa] of the corotated energy."""
        return lame_parameters(self.youngs_modulus, self.poisson_ratio)

    def wave_speed(self) -> float:
        """Pressure (P-) wave speed ``sqrt((lam + 2 mu) / rho)`` [m/s]."""
        mu, lam = self.lame
        return math.sqrt((lam + 2.0 * mu) / self.density)
