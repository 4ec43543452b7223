# SPDX-License-Identifier: GPL-3.0-or-later
"""Property definitions used by more than one PropertyGroup, so their limits cannot drift.

``Object.elastic_anim`` (the object's base constants) and ``Object.elastic_anim.segments[j]``
(one bounce's own constants) take kappa, R and mu from the same factories.
"""

import math

from bpy.props import FloatProperty

#: Largest tilt of the contact force of one bounce (degrees): the refit's Max Tilt and the
#: limits of a bounce's Floor Tilt.
MAX_TILT_DEG = 45.0
MAX_TILT = math.radians(MAX_TILT_DEG)

#: Contact stiffness kappa of equation (1), N/m^3.
KAPPA = dict(name="Stiffness", default=1.0e4, min=1e-3, soft_min=1e2, soft_max=1e9, precision=1,
             step=1000)
#: Default contact damping R, N s/m: a 1 kg ball of radius 1 m at the default kappa leaves the
#: floor with about 4/5 of its landing speed (6 bounces from 2 m). A flat face lands stiffer
#: (its contact is shorter, so the same R takes less of its energy), which is why R is not
#: lower: with R = 1 and mu = 0.5 a cube bounced as a superball and an edge landing could
#: throw it backwards.
DAMPING_DEFAULT = 5.0
#: Default Coulomb friction coefficient mu in Blender: low enough that an edge landing of a
#: lively box does not turn its forward throw around (the engine's scene files keep 0.5).
FRICTION_DEFAULT = 0.1
#: Contact damping R, N s/m.
DAMPING = dict(name="Damping", default=DAMPING_DEFAULT, min=0.0, soft_max=100.0)
#: Coulomb friction coefficient mu (RIGID contact model), dimensionless.
FRICTION = dict(name="Friction", default=FRICTION_DEFAULT, min=0.0, soft_max=2.0, precision=3, step=1)

#: Version of the defaults above: objects set up (enabled or baked) by an extension with older
#: defaults keep the values they were made with (``ui/properties.keep_made_with_defaults``).
DEFAULTS_VERSION = 1
#: The base values' defaults before ``DEFAULTS_VERSION`` 1.
LEGACY_DEFAULTS = {"damping": 1.0, "friction": 0.5}


def kappa_property(description: str, update=None):
    """A ``FloatProperty`` for kappa (N/m^3) with the shared limits."""
    return FloatProperty(description=description, update=update, **KAPPA)


def damping_property(description: str, update=None):
    """A ``FloatProperty`` for R (N s/m) with the shared limits."""
    return FloatProperty(description=description, update=update, **DAMPING)


def friction_property(description: str, update=None):
    """A ``FloatProperty`` for the friction coefficient mu with the shared limits."""
    return FloatProperty(description=description, update=update, **FRICTION)
