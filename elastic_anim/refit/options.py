"""What a refit is asked to do (``RefitOptions``) and what it gives back (``RefitResult``).

This module imports nothing from the rest of the refit package, so every other module may
import it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError

#: How the segments' constants are fitted: ``auto`` (sequential, then joint if that lowers the
#: error), ``joint`` (all segments at once) or ``sequential`` (segment by segment, the paper).
MODES = ("auto", "joint", "sequential")

#: Largest tilt (degrees) of F_hat away from the collider normal a refit may use: beyond it
#: the force would read as a push along the floor, not a bounce.
MAX_DEFLECTION_DEG = 45.0

#: Largest friction coefficient a refit with ``fit_friction`` may give a bounce (beyond ~1.5
#: rubber on concrete; more only makes the contact stick sooner).
MAX_FIT_FRICTION = 2.0


@dataclass
class RefitOptions:
    """Controls of the refit.

    ``mode``: one of ``MODES``; ``fit_launch_velocity``: the launch velocity moves too (so
    ``start 0`` can be reached); ``max_deflection_deg``: tilt of F_hat each bounce may use,
    0..``MAX_DEFLECTION_DEG`` degrees (0: none); ``kappa_range``: kappa stays within
    [k0/f, k0*f]; ``damping_range``: R stays within [0, f * m / T_c] (T_c the contact's
    original duration, s); ``regularization``: weight of the pull towards the starting values;
    ``tolerance``: a marker is reached when its error is below this fraction of the mean bounce
    length; ``max_iterations``: of each Levenberg-Marquardt fit; ``fit_friction``: each
    bounce's friction mu moves too, within [0, ``MAX_FIT_FRICTION``] (RIGID model: a physical
    way to shorten or lengthen a bounce along the floor); ``single_precision``: the constants
    and launch velocity the fit evaluates (and returns) are rounded to float32, so a host that
    stores them in single precision (Blender's float properties) simulates exactly the
    returned trajectory again (and may reuse it instead), and the final run reuses the
    contacts the fit integrated.
    """

    mode: str = "auto"
    fit_launch_velocity: bool = False
    max_deflection_deg: float = 0.0
    kappa_range: float = 20.0
    # A contact of duration T_c is critically damped near R = 2 pi m / T_c: beyond that a
    # trial contact sticks (no lift-off, thousands of steps). 4 m / T_c is about 0.64 of
    # critical, a restitution of about 0.07: enough to all but stop a bounce.
    damping_range: float = 4.0
    regularization: float = 1e-6
    tolerance: float = 1e-3
    max_iterations: int = 15
    fit_friction: bool = False
    single_precision: bool = False

    def validate(self):
        """Raise ``ParameterError`` naming the first option out of range."""
        if self.mode not in MODES:
            raise ParameterError("mode", f"must be one of {', '.join(MODES)}, got {self.mode!r}")
        if not 0.0 <= self.max_deflection_deg <= MAX_DEFLECTION_DEG:
            raise ParameterError("max_deflection_deg",
                                 f"must be within 0..{MAX_DEFLECTION_DEG:g}, got {self.max_deflection_deg}")
        if self.kappa_range < 1.0 or self.damping_range <= 0.0:
            raise ParameterError("kappa_range", "ranges must be >= 1 (kappa) and > 0 (damping)")


@dataclass
class RefitResult:
    """Fitted constants, the new trajectory and how close each marker came to its target.

    ``segments``: fitted ``ContactParams`` per contact; ``launch_velocity`` (3,) m/s;
    ``trajectory``: the ``Trajectory`` re-simulated with them; ``targets``: {(kind, j): (3,) m};
    ``residuals``: [{"contact", "kind", "error"}] with the error in m (None: no such contact);
    ``messages``: one plain sentence per marker out of tolerance; ``mode``: the mode whose
    result was kept; ``iterations``: of all LM fits; ``seconds``: wall time;
    ``total_error``: root of the summed squared errors, m; ``bounce_length``: mean distance
    between landings, m (the scale of ``RefitOptions.tolerance``).
    """

    segments: list
    launch_velocity: np.ndarray
    trajectory: object
    targets: dict
    residuals: list
    messages: list
    mode: str
    iterations: int
    seconds: float
    total_error: float = 0.0
    bounce_length: float = 0.0
