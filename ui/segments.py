# SPDX-License-Identifier: GPL-3.0-or-later
"""Per-bounce constants and marker pins (their list and panel: ``ui/direct.py``).

``Object.elastic_anim.segments[j]`` is bounce j: the constants contact j uses (segment j runs
from the start of contact j to the start of contact j+1), the targets of its two markers
after the last refit and how far the bake is from them. ``Object.elastic_anim.pins`` holds
the markers the artist dragged (kind, contact, world position). Both are plain Blender data:
they survive save/reload and undo.
"""

import bpy
from bpy.props import BoolProperty, FloatProperty, FloatVectorProperty, IntProperty, StringProperty

from . import fields, hooks

#: Residual value meaning "this marker has no target".
NO_RESIDUAL = -1.0


def _bounce_edited(self, context):
    """kappa/R/mu/tilt of a bounce edited: the operators' ``hooks.BOUNCE_EDITED`` callback marks
    it as no longer following the base values and schedules a rebake (it ignores the writes
    of the extension itself)."""
    hooks.call(hooks.BOUNCE_EDITED, self)


class ElasticAnimSegment(bpy.types.PropertyGroup):
    """Bounce j (``Object.elastic_anim.segments[j]``): its constants and marker targets."""

    custom: BoolProperty(
        name="Edited", default=False,
        description="The bounce has its own constants (refit or edited); off: it uses the "
                    "object's Stiffness, Damping and Friction")
    kappa: fields.kappa_property("Contact stiffness kappa of this bounce (N/m^3)",
                                 update=_bounce_edited)
    damping: fields.damping_property("Contact damping R of this bounce (N s/m)",
                                     update=_bounce_edited)
    friction: fields.friction_property("Friction coefficient mu of this bounce (Rigid contact "
                                       "model)", update=_bounce_edited)
    tilt: FloatVectorProperty(
        name="Floor Tilt", size=2, default=(0.0, 0.0), subtype='NONE', unit='ROTATION',
        min=-fields.MAX_TILT, max=fields.MAX_TILT, update=_bounce_edited,
        description="Deflection of the contact force about two floor-tangent axes (set by a "
                    "refit with Floor Tilt on; a bumpy floor)")
    frame: FloatProperty(name="Frame", options={'HIDDEN'},
                         description="Frame at which the contact starts (last bake)")
    start_target: FloatVectorProperty(size=3, subtype='TRANSLATION', unit='LENGTH',
                                      options={'HIDDEN'})
    end_target: FloatVectorProperty(size=3, subtype='TRANSLATION', unit='LENGTH',
                                    options={'HIDDEN'})
    has_start_target: BoolProperty(options={'HIDDEN'})
    has_end_target: BoolProperty(options={'HIDDEN'})
    start_relocated: BoolProperty(options={'HIDDEN'},
                                  description="The refit relocated the start marker (cone)")
    end_relocated: BoolProperty(options={'HIDDEN'},
                                description="The refit relocated the end marker (cone)")
    start_residual: FloatProperty(default=NO_RESIDUAL, unit='LENGTH', options={'HIDDEN'},
                                  description="Distance of the baked start marker from its target")
    end_residual: FloatProperty(default=NO_RESIDUAL, unit='LENGTH', options={'HIDDEN'},
                                description="Distance of the baked end marker from its target")

    @property
    def residual(self) -> float:
        """Largest distance (m) of this bounce's markers from their targets; -1 if none."""
        return max(self.start_residual, self.end_residual)


class ElasticAnimPin(bpy.types.PropertyGroup):
    """A marker the artist placed (``Object.elastic_anim.pins``): the refit aims at it."""

    kind: StringProperty(name="Marker", default="end", description="'start' or 'end'")
    contact: IntProperty(name="Contact", default=0, min=0)
    position: FloatVectorProperty(name="Position", size=3, subtype='TRANSLATION', unit='LENGTH',
                                  description="Where the marker is pinned (world, m)")


def find_pin(settings, kind: str, contact: int):
    """The pin of marker (kind, contact) or None."""
    for pin in settings.pins:
        if pin.kind == kind and pin.contact == contact:
            return pin
    return None


#: Registered before ``ElasticAnimSettings`` (they are its member types).
PROPERTY_CLASSES = (ElasticAnimSegment, ElasticAnimPin)
