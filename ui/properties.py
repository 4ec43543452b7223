# SPDX-License-Identifier: GPL-3.0-or-later
"""Settings stored on every object: ``Object.elastic_anim`` (public identifiers).

``ElasticAnimSettings`` holds what the artist sets (SI units).

The contact model (``contact_model``: 'RIGID', the default for new objects, or 'PAPER') is
the artist's choice in the hidden ``contact_model_code`` (0 until chosen), else the model a
bake ran with (``bake.model_code``, part of the bake record: Clear resets it), else a rule:
files from before the contact models have neither, and Blender reads a missing property as
its default, so no default can be RIGID; an object without either reads as PAPER when the old
extension set it up (``enabled`` or baked) and as RIGID otherwise (a never-baked object has
no old result to keep). The bake writes ``bake.model_code`` before it enables and marks the
object (``operators/pipeline.py``), and switching ``enabled`` by hand stores the model the
object read as just before, so an object's model never changes by itself.
"""

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from ..elastic_anim.bem import NU_MAX
from . import fields, segments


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
    # The squash (operators/squash/): what the shape-key bake created.
    basis_created: BoolProperty(options={'HIDDEN'},
                                description="The bake added the 'Basis' shape key")
    shape_action_name: StringProperty(options={'HIDDEN'},
                                      description="Action of ours on the mesh's shape keys")
    shape_had_animation_data: BoolProperty(options={'HIDDEN'})
    shape_prev_action_name: StringProperty(options={'HIDDEN'})
    shape_prev_action_slot: StringProperty(options={'HIDDEN'})
    shape_prev_fake_user: BoolProperty(options={'HIDDEN'})
    squash_frames: IntProperty(options={'HIDDEN'})
    peak_pressure: FloatProperty(options={'HIDDEN'}, description="Pa")
    proxy_nodes: IntProperty(options={'HIDDEN'})
    # The contact model the bake ran with (``contact_model``'s code; 0: none recorded).
    model_code: IntProperty(options={'HIDDEN'}, min=0,
                            description="Contact model of the bake (1 Rigid, 2 Paper)")


#: ``contact_model_code`` values: not chosen yet, then the ``contact_model`` items.
MODEL_UNSET = 0
MODEL_RIGID = 1
MODEL_PAPER = 2
#: Accuracy of the motion (``Object.elastic_anim.accuracy``); the tolerances are the engine's
#: (``operators.gather.inputs.ACCURACY_RTOL``).
ACCURACY_ITEMS = [
    ('FINAL', "Final", "Contact times within about 1e-5 s of an exact integration (tolerance 1e-8)"),
    ('DRAFT', "Draft", "About twice as fast; contact times within about 5e-4 s (tolerance 1e-6)"),
]
CONTACT_MODEL_ITEMS = (
    ('RIGID', "Rigid", "Physical contact: the push along the floor's normal at the contact, "
     "friction, spin from the torque (every shape bounces forward)", MODEL_RIGID),
    ('PAPER', "Paper", "The paper's equation (1): push towards the centre of mass, rolling "
     "imposed (exact for a ball; files made before the models keep it)", MODEL_PAPER),
)


def stored_model_code(settings) -> int:
    """The artist's choice, else the last bake's model, else ``MODEL_UNSET``."""
    code = settings.contact_model_code
    return code if code != MODEL_UNSET else settings.bake.model_code


def resolved_model_code(settings) -> int:
    """The contact model code of ``settings``: the stored one (``stored_model_code``), or for
    an object without one PAPER if the old extension set it up (enabled or baked), else RIGID."""
    code = stored_model_code(settings)
    if code != MODEL_UNSET:
        return code
    return MODEL_PAPER if (settings.enabled or settings.bake.baked) else MODEL_RIGID


def stamp_contact_model(settings) -> None:
    """Record the model a bake runs with in the bake record (before the bake marks the
    object baked and enabled), unless one is stored already."""
    if stored_model_code(settings) == MODEL_UNSET:
        settings.bake.model_code = resolved_model_code(settings)


def keep_made_with_defaults(settings) -> None:
    """An object set up (enabled or baked) by an extension with older defaults
    (``fields.DEFAULTS_VERSION``) keeps the base and per-bounce values it was made with: Blender
    saves only the values that were set, so those left at the old defaults are stored as
    such (directly, so no update callback marks a bounce edited). Then the object is stamped
    with the current version. Objects never set up are left alone: they read today's defaults."""
    if settings.enabled or settings.bake.baked:
        _upgrade_defaults(settings, True)


def stamp_defaults(settings) -> None:
    """The bake sets an object up: record the defaults' version it reads (an object set up
    before keeps its old values first, as in ``keep_made_with_defaults``)."""
    _upgrade_defaults(settings, settings.enabled or settings.bake.baked)


def _upgrade_defaults(settings, was_set_up: bool) -> None:
    """Stamp ``settings`` with today's defaults version; ``was_set_up``: it was set up with
    the older ones, so store those where the file holds none first."""
    if settings.defaults_version >= fields.DEFAULTS_VERSION:
        return
    if was_set_up:
        for holder in (settings, *settings.segments):
            for name, value in fields.LEGACY_DEFAULTS.items():
                if holder.get(name) is None:
                    holder[name] = value
    settings.defaults_version = fields.DEFAULTS_VERSION


def _get_contact_model(self) -> int:
    return resolved_model_code(self)


def _set_contact_model(self, value: int) -> None:
    self.contact_model_code = value


def _enabled_changed(self, context) -> None:
    """``enabled`` just changed: store the model the object read as before the change (it
    was ``not self.enabled``), so switching it does not switch the model."""
    was_set_up = (not self.enabled) or self.bake.baked
    if stored_model_code(self) == MODEL_UNSET:
        self.contact_model_code = MODEL_PAPER if was_set_up else MODEL_RIGID
    _upgrade_defaults(self, was_set_up)


#: ``squash_storage_code`` values: not chosen yet, then the ``squash_storage`` items.
STORAGE_UNSET = 0
STORAGE_FRAMES = 1
STORAGE_COMPACT = 2
STORAGE_ITEMS = (
    ('COMPACT', "Compact", "Per-frame keys on a hidden cage of a few thousand nodes that "
     "moves the mesh (a geometry-nodes modifier); Frames where the cage cannot hold the "
     "squash to 0.1% of the body size or the mesh is too small for it to pay", STORAGE_COMPACT),
    ('FRAMES', "Frames", "One full shape key 'EA <frame>' per contact frame on the mesh "
     "(largest files; what FBX and glTF export)", STORAGE_FRAMES),
)


def resolved_storage_code(settings) -> int:
    """The squash storage of ``settings``: the stored code, else FRAMES for an object baked
    before the setting existed (Blender reads the missing code as 0: it keeps the keys it
    had), else COMPACT. The squash stamps the code it bakes with (``stamp_storage``)."""
    code = settings.squash_storage_code
    if code != STORAGE_UNSET:
        return code
    return STORAGE_FRAMES if settings.bake.baked else STORAGE_COMPACT


def stamp_storage(settings, code: int) -> None:
    """Store ``code`` (what a bake resolved before it marked the object baked) unless a
    storage is stored already."""
    if settings.squash_storage_code == STORAGE_UNSET:
        settings.squash_storage_code = code


def _get_storage(self) -> int:
    return resolved_storage_code(self)


def _set_storage(self, value: int) -> None:
    self.squash_storage_code = value


def _collider_poll(self, obj) -> bool:
    """Only mesh objects other than the body itself can be colliders."""
    return obj.type == 'MESH' and obj != self.id_data


class ElasticAnimSettings(bpy.types.PropertyGroup):
    """Bounce settings of one object (``Object.elastic_anim``); SI units throughout."""

    enabled: BoolProperty(
        name="Enabled", default=False, update=_enabled_changed,
        description="Simulate this object (set by Bake; tools/bake_blend.py bakes every "
                    "enabled object)")
    contact_model: EnumProperty(
        name="Contact Model", items=CONTACT_MODEL_ITEMS, get=_get_contact_model,
        set=_set_contact_model,
        description="How the floor pushes back: Rigid (physical, the default) or Paper "
                    "(the paper's equation (1), for reproducing it)")
    defaults_version: IntProperty(
        default=0, min=0, options={'HIDDEN'},
        description="Version of the defaults the object was set up with (0: an earlier "
                    "extension; see keep_made_with_defaults)")
    contact_model_code: IntProperty(
        default=MODEL_UNSET, min=0, max=MODEL_PAPER, options={'HIDDEN'},
        description="Stored contact model (0: not chosen, read as Paper for objects the "
                    "old extension set up)")
    friction: fields.friction_property(
        "Coulomb friction coefficient mu at the contact (Rigid model); higher grips more: "
        "spin and slowdown along the floor")
    mass: FloatProperty(
        name="Mass", default=1.0, min=1e-6, soft_min=1e-3, soft_max=1e3, unit='MASS',
        description="Mass of the body (kg)")
    kappa: fields.kappa_property(
        "Contact stiffness kappa of equation (1), N/m^3: force per penetrating volume. Lower "
        "is softer and sinks deeper")
    damping: fields.damping_property(
        "Contact damping R (N s/m), acts only while in contact; higher loses more height per "
        "bounce")
    accuracy: EnumProperty(
        name="Accuracy", items=ACCURACY_ITEMS, default='FINAL',
        description="How exactly the motion is integrated: Final (contact times within about "
                    "1e-5 s, what renders) or Draft (about twice as fast for bakes and refits "
                    "while directing, contact times within about 5e-4 s)")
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
        description="Mesh the body bounces on: a flat one is an infinite plane, any other a mesh "
                    "collider; with no Floor and no Colliders, the world floor z = 0")
    collider_collection: PointerProperty(
        type=bpy.types.Collection, name="Colliders",
        description="Collection of static colliders: every mesh object in it (and in its child "
                    "collections) is a solid or one-sided surface the body bounces off, as it "
                    "is at the first frame; used together with the Floor. With neither, the "
                    "world floor z = 0")
    use_scene_range: BoolProperty(
        name="Scene Range", default=True,
        description="Bake the scene's frame range; off: use the start and end below")
    frame_start: IntProperty(name="Start", default=1, min=0,
                             description="First baked frame (the initial pose, t = 0)")
    frame_end: IntProperty(name="End", default=250, min=0, description="Last baked frame")
    bake: PointerProperty(type=ElasticAnimBakeState, options={'HIDDEN'})
    # Directing the bounce: per-bounce constants, pins and refit options.
    segments: CollectionProperty(type=segments.ElasticAnimSegment, name="Bounces")
    active_segment: IntProperty(name="Active Bounce", default=0, options={'HIDDEN'})
    pins: CollectionProperty(type=segments.ElasticAnimPin, name="Pinned Markers")
    auto_refit: BoolProperty(
        name="Auto Refit", default=True,
        description="Refit and rebake as soon as a dragged marker is released")
    refit_mode: EnumProperty(
        name="Refit Mode", default='AUTO',
        items=(('AUTO', "Auto", "Bounce by bounce, then all together if a marker just misses "
                                "and that lands closer"),
               ('JOINT', "Joint", "All bounces at once (also trades the errors of markers "
                                  "out of reach between bounces)"),
               ('SEQUENTIAL', "Sequential", "Bounce by bounce, as in the paper")),
        description="How the per-bounce constants are fitted to the markers")
    fit_launch_velocity: BoolProperty(
        name="Fit Launch Velocity", default=False,
        description="Let the refit change the launch velocity (needed to move the first "
                    "landing)")
    use_deflection: BoolProperty(
        name="Floor Tilt", default=False,
        description="Let the refit tilt the contact force of each bounce (a bumpy floor), "
                    "needed for sideways moves")
    fit_friction: BoolProperty(
        name="Fit Friction", default=False,
        description="Let the refit change each bounce's friction (Rigid model): a physical "
                    "way to shorten or lengthen a bounce along the floor")
    max_deflection_deg: FloatProperty(
        name="Max Tilt", default=10.0, min=0.0, max=fields.MAX_TILT_DEG, subtype='NONE',
        description="Largest tilt of the contact force per bounce, degrees (with Floor Tilt)")
    launch_fitted: BoolProperty(options={'HIDDEN'},
                                description="initial_velocity was set by a refit")
    base_velocity: FloatVectorProperty(size=3, options={'HIDDEN'},
                                       description="initial_velocity before the first refit")
    refit_report: StringProperty(options={'HIDDEN'},
                                 description="Summary of the last refit ('!' lines: warnings)")
    # The squash at every contact.
    deform: BoolProperty(
        name="Deform", default=True,
        description="Squash the mesh at every frame in contact (BEM elasticity), baked onto "
                    "shape keys 'EA <frame>'")
    poisson_ratio: FloatProperty(
        name="Poisson's Ratio", default=0.45, min=0.0, max=NU_MAX, precision=3, step=1,
        description="How much the body bulges sideways when squashed; near 0.5 it keeps its "
                    "volume")
    youngs_modulus: FloatProperty(
        name="Young's Modulus", default=1.0e5, min=1.0, soft_min=1.0e3, soft_max=1.0e9,
        precision=0, step=10000,
        description="Stiffness of the material (Pa); only scales the reported contact pressure "
                    "(the squash itself follows the contact)")
    bem_nodes: IntProperty(
        name="BEM Nodes", default=800, min=20, max=4000, soft_min=100, soft_max=2000,
        description="Node budget of the surface the elasticity is solved on (finer meshes get "
                    "a coarser proxy); more is finer and slower")
    # How the squash is stored (``operators/squash/``): see resolved_storage_code.
    squash_storage: EnumProperty(
        name="Storage", items=STORAGE_ITEMS, get=_get_storage, set=_set_storage,
        description="Where the squash is saved: Compact (keys on a hidden cage of ours that "
                    "deforms the mesh, several times smaller files) or Frames (a full shape "
                    "key per contact frame on the mesh, for FBX / glTF export)")
    squash_storage_code: IntProperty(
        default=STORAGE_UNSET, min=0, max=STORAGE_COMPACT, options={'HIDDEN'},
        description="Stored squash storage (0: not chosen, read as Frames for objects baked "
                    "before the setting existed)")
    squash_cage: PointerProperty(
        type=bpy.types.Object, options={'HIDDEN'},
        description="The hidden cage object of a Compact squash (ours: Clear removes it)")
    # The physics body of a mesh that is not a closed solid (open, holed, loose parts).
    physics_proxy: EnumProperty(
        name="Physics Body", default='AUTO',
        items=(('AUTO', "Auto", "The mesh itself when it is a closed solid, else a watertight "
                "voxel proxy of it"),
               ('MESH', "Mesh", "The mesh itself; an open mesh is refused"),
               ('VOXEL', "Voxel Proxy", "Always a watertight voxel proxy of the mesh")),
        description="What the bounce and the squash are computed on; the mesh's own vertices "
                    "(topology, UVs, groups) follow it")

    def frame_range(self, scene) -> tuple[int, int]:
        """(first, last) frame of the bake, inclusive."""
        if self.use_scene_range:
            return int(scene.frame_start), int(scene.frame_end)
        return int(self.frame_start), int(self.frame_end)


#: Registration order matters: nested groups first.
CLASSES = segments.PROPERTY_CLASSES + (ElasticAnimBakeState, ElasticAnimSettings)
