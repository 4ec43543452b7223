# SPDX-License-Identifier: GPL-3.0-or-later
"""Property definitions used by more than one PropertyGroup, so their limits cannot drift.

``Object.elastic_anim`` (the object's base constants) and ``Object.elastic_anim.segments[j]``
(one bounce's own constants) take kappa, R and mu from the same factories.
"""

import math

from bpy.props import FloatProperty

from ..elastic_anim.dynamics import DEFAULT_FRICTION

#: Largest tilt of the contact force of one bounce (degrees): the refit's Max Tilt and the
#: limits of a bounce's Floor Tilt.
MAX_TILT_DEG = 45.0
MAX_TILT = math.radians(MAX_TILT_DEG)

#: Contact stiffness kappa of equation (1), N/m^3.
KAPPA = dict(name="Stiffness", default=1.0e4, min=1e-3, soft_min=1e2, soft_max=1e9, precision=1,
             step=1000)
#: Contact damping R, N s/m.
DAMPING = dict(name="Damping", default=1.0, min=0.0, soft_max=100.0)
#: Coulomb friction coefficient mu (RIGID contact model), dimensionless.
FRICTION = dict(name="Friction", default=DEFAULT_FRICTION, min=0.0, soft_max=2.0, precision=3, step=1)


def kappa_property(description: str, update=None):
    """A ``FloatProperty`` for kappa (N/m^3) with the shared limits."""
    return FloatProperty(description=description, update=update, **KAPPA)


def damping_property(description: str, update=None):
    """A ``FloatProperty`` for R (N s/m) with the shared limits."""
    return FloatProperty(description=description, update=update, **DAMPING)


def friction_property(description: str, update=None):
    """A ``FloatProperty`` for the friction coefficient mu with the shared limits."""
    return FloatProperty(description=description, update=update, **FRICTION)
