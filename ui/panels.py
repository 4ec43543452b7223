# SPDX-License-Identifier: GPL-3.0-or-later
"""3D View sidebar, tab "Elastic": bake buttons, status and settings."""

import bpy

from . import idnames


class ElasticPanel:
    """Where every panel of ours lives (3D View sidebar, tab "Elastic"); shown for meshes."""

    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Elastic"

    @classmethod
    def poll(cls, context):
        obj = context.object
        return obj is not None and obj.type == 'MESH'


def settings_column(layout, context, names=()):
    """(``Object.elastic_anim`` of the active object, a property-split column to draw it in),
    with the settings ``names`` already drawn in it, in order."""
    layout.use_property_split = True
    layout.use_property_decorate = False
    settings, col = context.object.elastic_anim, layout.column()
    for name in names:
        col.prop(settings, name)
    return settings, col


class VIEW3D_PT_elastic_anim(ElasticPanel, bpy.types.Panel):
    """Bake / Clear and the state of the bake of the active object."""

    bl_idname = idnames.MAIN_PANEL
    bl_label = "Elastic Anim"

    def draw_header(self, context):
        self.layout.prop(context.object.elastic_anim, "enabled", text="")

    def draw(self, context):
        layout = self.layout
        settings = context.object.elastic_anim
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
        col.prop(settings, "collider")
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
        sub.enabled = not settings.use_scene_range
        sub.prop(settings, "frame_start")
        sub.prop(settings, "frame_end")


class VIEW3D_PT_elastic_anim_squash(ElasticPanel, bpy.types.Panel):
    """The squash at every contact (shape keys): material and BEM resolution."""

    bl_label = "Squash"
    bl_parent_id = idnames.MAIN_PANEL

    def draw_header(self, context):
        self.layout.prop(context.object.elastic_anim, "deform", text="")

    def draw(self, context):
        settings, col = settings_column(self.layout, context)
        col.enabled = settings.deform
        col.prop(settings, "poisson_ratio")
        col.prop(settings, "youngs_modulus")
        col.prop(settings, "bem_nodes")
        state = settings.bake
        if state.baked and state.squash_frames:
            col.label(text=f"{state.squash_frames} squash frames, peak "
                           f"{state.peak_pressure / 1000.0:.3g} kPa", icon='MOD_SOFT')


CLASSES = (VIEW3D_PT_elastic_anim, VIEW3D_PT_elastic_anim_physics,
           VIEW3D_PT_elastic_anim_launch, VIEW3D_PT_elastic_anim_squash)
