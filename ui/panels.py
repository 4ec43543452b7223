# SPDX-License-Identifier: GPL-3.0-or-later
"""3D View sidebar, tab "Elastic": bake buttons, status and settings.

The panels show for a mesh object and for anything of ours that belongs to one (a marker
Empty, the path curve): then they show the settings and bounces of that owner, so the tab
stays while the artist directs the bounce.
"""

import bpy

from . import idnames

#: Custom property (an Object pointer) on every marker Empty and path curve: the baked object.
OWNER_PROP = "elastic_anim_owner"


def owner_of(obj):
    """The mesh object whose settings the panels show for ``obj`` (itself, or the owner of a
    marker / path of ours), else None."""
    if obj is None:
        return None
    if obj.type == 'MESH':
        return obj
    owner = obj.get(OWNER_PROP)
    if isinstance(owner, bpy.types.Object) and owner.type == 'MESH':
        return owner
    return None


class ElasticPanel:
    """Where every panel of ours lives (3D View sidebar, tab "Elastic"); shown for meshes and
    for the markers and paths of baked meshes."""

    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Elastic"

    @classmethod
    def poll(cls, context):
        return owner_of(context.object) is not None


def settings_of(context):
    """``Object.elastic_anim`` of the object the panels show (see ``owner_of``)."""
    return owner_of(context.object).elastic_anim


def settings_column(layout, context, names=()):
    """(``Object.elastic_anim`` of the shown object, a property-split column to draw it in),
    with the settings ``names`` already drawn in it, in order."""
    layout.use_property_split = True
    layout.use_property_decorate = False
    settings, col = settings_of(context), layout.column()
    for name in names:
        col.prop(settings, name)
    return settings, col


class VIEW3D_PT_elastic_anim(ElasticPanel, bpy.types.Panel):
    """Bake / Clear and the state of the bake of the active object."""

    bl_idname = idnames.MAIN_PANEL
    bl_label = "Elastic Anim"

    def draw_header(self, context):
        self.layout.prop(settings_of(context), "enabled", text="")

    def draw(self, context):
        layout = self.layout
        owner = owner_of(context.object)
        settings = owner.elastic_anim
        if owner != context.object:
            layout.label(text=f"{context.object.name} of {owner.name}", icon='EMPTY_DATA')
        row = layout.row(align=True)
        row.scale_y = 1.3
        row.operator(idnames.BAKE, text="Rebake" if settings.bake.baked else "Bake",
                     icon='PHYSICS')
        row.operator(idnames.CLEAR_BAKE, text="Clear", icon='X')
        layout.operator(idnames.SELECT_PROBLEM_EDGES, icon='EDGESEL')
        state = settings.bake
        if state.baked:
            layout.label(text=f"Baked frames {state.frame_start}-{state.frame_end}, "
                              f"{state.contacts} contacts", icon='CHECKMARK')
        else:
            layout.label(text="Not baked", icon='INFO')


class VIEW3D_PT_elastic_anim_physics(ElasticPanel, bpy.types.Panel):
    """Contact model, mass, contact constants and the floor."""

    bl_label = "Physics"
    bl_parent_id = idnames.MAIN_PANEL

    def draw(self, context):
        settings, col = settings_column(self.layout, context, ("contact_model", "mass", "kappa", "damping"))
        row = col.row()
        row.active = settings.contact_model == 'RIGID'     # PAPER has no friction
        row.prop(settings, "friction")
        col.prop(settings, "air_drag")
        col.prop(settings, "accuracy")
        col.prop(settings, "collider")
        col.prop(settings, "collider_collection")
        col.prop(settings, "physics_proxy")
        scene = context.scene
        if scene.use_gravity:
            g = scene.gravity
            col.label(text=f"Gravity (scene): {g[0]:.2f}, {g[1]:.2f}, {g[2]:.2f} m/s\u00b2")
        else:
            col.label(text="Gravity off in the scene settings", icon='ERROR')


class VIEW3D_PT_elastic_anim_launch(ElasticPanel, bpy.types.Panel):
    """Initial velocity, spin and the frame range."""

    bl_label = "Launch"
    bl_parent_id = idnames.MAIN_PANEL

    def draw(self, context):
        settings, col = settings_column(self.layout, context,
                                        ("initial_velocity", "initial_angular_velocity", "use_scene_range"))
        sub = col.column(align=True)
        if settings.use_scene_range:          # the range the bake uses: the scene's
            sub.enabled = False
            sub.prop(context.scene, "frame_start", text="Start")
            sub.prop(context.scene, "frame_end", text="End")
        else:
            sub.prop(settings, "frame_start")
            sub.prop(settings, "frame_end")


class VIEW3D_PT_elastic_anim_squash(ElasticPanel, bpy.types.Panel):
    """The squash at every contact (shape keys): material and BEM resolution."""

    bl_label = "Squash"
    bl_parent_id = idnames.MAIN_PANEL

    def draw_header(self, context):
        self.layout.prop(settings_of(context), "deform", text="")

    def draw(self, context):
        settings, col = settings_column(self.layout, context)
        col.enabled = settings.deform
        col.prop(settings, "poisson_ratio")
        col.prop(settings, "youngs_modulus")
        col.prop(settings, "bem_nodes")
        col.prop(settings, "squash_storage")
        state = settings.bake
        if state.baked and state.squash_frames:
            col.label(text=f"{state.squash_frames} squash frames, peak "
                           f"{state.peak_pressure / 1000.0:.3g} kPa", icon='MOD_SOFT')


CLASSES = (VIEW3D_PT_elastic_anim, VIEW3D_PT_elastic_anim_physics,
           VIEW3D_PT_elastic_anim_launch, VIEW3D_PT_elastic_anim_squash)
