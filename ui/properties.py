# SPDX-License-Identifier: GPL-3.0-or-later
"""Settings stored on every object: ``Object.elastic_anim`` (public identifiers).

``ElasticAnimSettings`` holds what the artist sets (SI units). ``ElasticAnimBakeState``
(``Object.elastic_anim.bake``) is bookkeeping written by the bake operator so that
``elastic_anim.clear_bake`` can put the object back exactly as it was; it is not meant to be
edited by hand.
"""

import bpy
from bpy.props import (BoolProperty, FloatProperty, FloatVectorProperty, IntProperty,
                       PointerProperty, StringProperty)


class ElasticAnimBakeState(bpy.types.PropertyGroup):
    """What a bake changed, so it can be undone (``Object.elastic_anim.bake``)."""

    baked: BoolProperty(name="Baked", default=False, options={'HIDDEN'})
    action_name: StringProperty(
        name="Baked Action", options={'HIDDEN'},
        description="Name of the action the bake created (the only one Clear removes)")
    had_animation_data: BoolProperty(options={'HIDDEN'})
    prev_action_name: StringProperty(options={'HIDDEN'},
                                     description="Action assigned before the bake ('' = none)")
    prev_action_slot: StringProperty(options={'HIDDEN'},
                                     description="Identifier of its slot (Blender 4.4+)")
    prev_action_fake_user: BoolProperty(options={'HIDDEN'})
    prev_rotation_mode: StringProperty(options={'HIDDEN'}, default="XYZ")
    prev_location: FloatVectorProperty(size=3, options={'HIDDEN'})
    prev_rotation_quaternion: FloatVectorProperty(size=4, default=(1.0, 0.0, 0.0, 0.0),
                                                  options={'HIDDEN'})
    prev_rotation_euler: FloatVectorProperty(size=3, options={'HIDDEN'})
    prev_rotation_axis_angle: FloatVectorProperty(size=4, default=(0.0, 0.0, 1.0, 0.0),
                                                  options={'HIDDEN'})
    prev_matrix_basis: FloatVectorProperty(size=16, options={'HIDDEN'},
                                           description="matrix_basis before the bake, row major")
    prev_scale: FloatVectorProperty(size=3, default=(1.0, 1.0, 1.0), options={'HIDDEN'})
    frame_start: IntProperty(options={'HIDDEN'})
    frame_end: IntProperty(options={'HIDDEN'})
    contacts: IntProperty(options={'HIDDEN'})
    seconds: FloatProperty(options={'HIDDEN'})


def _collider_poll(self, obj) -> bool:
    """Only mesh objects other than the body itself can be colliders."""
    return obj.type == 'MESH' and obj != self.id_data


class ElasticAnimSettings(bpy.types.PropertyGroup):
    """Bounce settings of one object (``Object.elastic_anim``); SI units throughout."""

    enabled: BoolProperty(
        name="Enabled", default=False,
        description="Simulate this object (set by Bake; tools/bake_blend.py bakes every "
                    "enabled object)")
    mass: FloatProperty(
        name="Mass", default=1.0, min=1e-6, soft_min=1e-3, soft_max=1e3, unit='MASS',
        description="Mass of the body (kg)")
    kappa: FloatProperty(
        name="Stiffness", default=1.0e4, min=1e-3, soft_min=1e2, soft_max=1e9, precision=1,
        step=1000,
        description="Contact stiffness kappa of equation (1), N/m^3: force per penetrating "
                    "volume. Lower is softer and sinks deeper")
    damping: FloatProperty(
        name="Damping", default=1.0, min=0.0, soft_max=100.0,
        description="Contact damping R (N s/m), acts only while in contact; higher loses "
                    "more height per bounce")
    air_drag: FloatProperty(
        name="Air Drag", default=0.0, min=0.0, soft_max=10.0,
        description="Linear air drag in flight (N s/m)")
    initial_velocity: FloatVectorProperty(
        name="Velocity", size=3, default=(0.0, 0.0, 0.0), subtype='VELOCITY', unit='VELOCITY',
        description="Velocity of the centre of mass at the first frame (m/s, world)")
    initial_angular_velocity: FloatVectorProperty(
        name="Spin", size=3, default=(0.0, 0.0, 0.0), subtype='XYZ',
        description="Angular velocity at the first frame (rad/s, world axes)")
    collider: PointerProperty(
        type=bpy.types.Object, name="Floor", poll=_collider_poll,
        description="Flat mesh the body bounces on (e.g. a plane); empty = the world floor z = 0")
    use_scene_range: BoolProperty(
        name="Scene Range", default=True,
        description="Bake the scene's frame range; off: use the start and end below")
    frame_start: IntProperty(name="Start", default=1, min=0,
                             description="First baked frame (the initial pose, t = 0)")
    frame_end: IntProperty(name="End", default=250, min=0, description="Last baked frame")
    bake: PointerProperty(type=ElasticAnimBakeState, options={'HIDDEN'})

    def frame_range(self, scene) -> tuple[int, int]:
        """(first, last) frame of the bake, inclusive."""
        if self.use_scene_range:
            return int(scene.frame_start), int(scene.frame_end)
        return int(self.frame_start), int(self.frame_end)


#: Registration order matters: nested groups first.
CLASSES = (ElasticAnimBakeState, ElasticAnimSettings)
