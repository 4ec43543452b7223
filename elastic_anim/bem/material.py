"""The material limits of the squash: one check, one ``NU_MAX``.

Linear isotropic elasticity needs E > 0 and -1 < nu < 0.5; the engine takes 0 <= nu <= NU_MAX:
negative ratios are not offered, and at nu -> 0.5 the kernels' 1 / (1 - 2 nu) terms make the
BEM singular (incompressible), so the bulge of a volume-keeping material is approached, not
reached.
"""

from __future__ import annotations

import math

from ..errors import ParameterError

#: largest Poisson's ratio accepted (the Blender property's maximum too)
NU_MAX = 0.4999


def check_material(youngs_modulus, poisson_ratio) -> tuple[float, float]:
    """Validate Young's modulus E [Pa] > 0 and Poisson's ratio nu in [0, NU_MAX].

    Returns (E, nu) as floats. Raises ParameterError (``field`` "youngs_modulus" or
    "poisson_ratio", named as the user sees them) on a non-number, a non-finite value or a
    value out of range.
    """
    try:
        e = float(youngs_modulus)
    except (TypeError, ValueError):
        raise ParameterError("youngs_modulus", "must be a number") from None
    if not math.isfinite(e) or e <= 0.0:
        raise ParameterError("youngs_modulus", f"must be a positive number of Pa, got {e}")
    try:
        nu = float(poisson_ratio)
    except (TypeError, ValueError):
        raise ParameterError("poisson_ratio", "must be a number") from None
    if not math.isfinite(nu) or not 0.0 <= nu <= NU_MAX:
        raise ParameterError("poisson_ratio", f"must be within 0 .. {NU_MAX}, got {nu}")
    return e, nu
