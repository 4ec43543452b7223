# SPDX-License-Identifier: GPL-3.0-or-later
"""What cannot be baked, refused before anything is read or written (changes nothing).

Every check raises ``BakeInputError`` (``MeshInputError`` for a mesh that is not a closed
solid) with a message that names the object and says what to do in Blender.
"""

from __future__ import annotations

import numpy as np

import bpy

from ...elastic_anim.bem import NU_MAX
from ...elastic_anim.errors import ParameterError
from ...elastic_anim.limits import (
    BYTES_PER_KEYFRAME,
    KEYED_CHANNELS,
    bake_memory,
    check_dynamics,
    check_frames,
    check_memory,
    check_speed,
    impact_speed,
)
from ...elastic_anim.mesh import PROXY_PROBLEMS
from .errors import BakeInputError, MeshInputError

#: Meshes with more vertices than this are refused (the squash and the proxy would take hours
#: and the memory of a workstation). A module constant so a studio (or a test) can change it.
MAX_VERTICES = 2_000_000

_ARTICLE = {'EMPTY': "an Empty", 'CURVE': "a Curve", 'SURFACE': "a Surface", 'META': "a Metaball",
            'FONT': "a Text", 'ARMATURE': "an Armature", 'LATTICE': "a Lattice",
            'CAMERA': "a Camera", 'LIGHT': "a Light", 'GPENCIL': "a Grease Pencil",
            'GREASEPENCIL': "a Grease Pencil", 'CURVES': "a Curves (hair)",
            'POINTCLOUD': "a Point Cloud", 'VOLUME': "a Volume", 'SPEAKER': "a Speaker",
            'LIGHT_PROBE': "a Light Probe"}


def finite(values) -> bool:
    return bool(np.all(np.isfinite(np.asarray(values, dtype=np.float64))))


def _library_name(idb) -> str:
    lib = getattr(idb, "library", None)
    return bpy.path.basename(lib.filepath) if lib is not None else ""


def check_object(obj) -> None:
    """Refuse what cannot be baked before anything is read or written (changes nothing).

    Raises:
        BakeInputError: the message names the object and says what to do.
    """
    if obj is None:
        raise BakeInputError("Nothing to bake: select a closed mesh object (e.g. Add > Mesh > "
                             "Ico Sphere) and make it active")
    if obj.type != 'MESH':
        kind = _ARTICLE.get(obj.type, f"a {obj.type.title()} object")
        raise BakeInputError(
            f"'{obj.name}' is {kind}, not a mesh: select a closed mesh object (a Curve, "
            "Surface, Metaball or Text can be turned into one with Object > Convert > Mesh)")
    if obj.library is not None:
        raise BakeInputError(
            f"'{obj.name}' is linked from the library '{_library_name(obj)}' and cannot be "
            "changed here: make it local first (Object > Relations > Make Local), or bake it "
            "in its own file")
    mesh = obj.data
    if mesh.library is not None and obj.elastic_anim.deform:
        raise BakeInputError(
            f"The mesh '{mesh.name}' of '{obj.name}' is linked from the library "
            f"'{_library_name(mesh)}', so the squash cannot add shape keys to it: make it "
            "local (Object > Relations > Make Local > Selected Objects and Data) or turn "
            "Squash (Deform) off")
    n = len(mesh.vertices)
    if n > MAX_VERTICES:
        raise BakeInputError(
            f"'{obj.name}' has {n:,} vertices, more than the {MAX_VERTICES:,} a bake accepts: "
            "bake a lower-resolution copy (e.g. Decimate or remove a Subdivision level and "
            "apply it) and add the detail back with a modifier afterwards")
    if n == 0 or len(mesh.polygons) == 0:
        raise MeshInputError(
            f"'{obj.name}' has an empty mesh ({n} vertices, no faces): give it closed "
            "geometry (in Edit Mode, Add > Ico Sphere) or bake another object", "empty")
    check_settings(obj)


def check_settings(obj) -> None:
    """Ranges of ``Object.elastic_anim`` (a script can store any value as an ID property)."""
    s = obj.elastic_anim
    where = f"'{obj.name}'"

    def bad(label, value, rule, panel="Elastic > Physics"):
        raise BakeInputError(f"{where}: {label} must be {rule}, got {value:g}: set it under "
                             f"{panel} in the sidebar")

    for label, value in (("Mass", s.mass), ("Stiffness (kappa)", s.kappa)):
        if not finite([value]) or value <= 0.0:
            bad(label, value, "a number greater than 0")
    for label, value in (("Damping (R)", s.damping), ("Air Drag", s.air_drag)):
        if not finite([value]) or value < 0.0:
            bad(label, value, "0 or more")
    for label, value in (("Velocity", s.initial_velocity), ("Spin", s.initial_angular_velocity)):
        if not finite(value):
            raise BakeInputError(f"{where}: the launch {label} {tuple(value)} is not a number: "
                                 "type real numbers under Elastic > Launch")
    for j, seg in enumerate(s.segments):
        if not seg.custom:
            continue
        if not finite([seg.kappa]) or seg.kappa <= 0.0:
            bad(f"Bounce {j} Stiffness", seg.kappa, "greater than 0", "Elastic > Direct")
        if not finite([seg.damping]) or seg.damping < 0.0:
            bad(f"Bounce {j} Damping", seg.damping, "0 or more", "Elastic > Direct")
    if s.deform:
        if not finite([s.youngs_modulus]) or s.youngs_modulus <= 0.0:
            bad("Young's Modulus", s.youngs_modulus, "greater than 0", "Elastic > Squash")
        if not finite([s.poisson_ratio]) or not 0.0 <= s.poisson_ratio <= NU_MAX:
            bad("Poisson's Ratio", s.poisson_ratio, f"within 0 .. {NU_MAX}", "Elastic > Squash")


#: what else to do about a mesh a physics proxy gets round, when Physics Body is Mesh
PROXY_HINT = "; or set Physics Body (Elastic > Physics) to Auto to bake it on a watertight proxy"


def mesh_error(obj, err, proxy_hint: bool = False) -> MeshInputError:
    """The engine's MeshError as a message saying what to do in Blender (with ``proxy_hint``
    also that a physics proxy would get round it, where one would)."""
    problem, count = getattr(err, "problem", ""), int(getattr(err, "count", 0))
    select = ("click Select Problem Edges (sidebar, Elastic) to select them, then fix them in "
              "Edit Mode")
    text = {
        "open": f"the mesh is open: {count} boundary edges (edges with only one face); "
                f"{select} (fill the holes, e.g. select the hole's edges and press F)",
        "non_manifold": f"the mesh is non-manifold: {count} edges are shared by more than two "
                        f"faces; {select} (delete or separate the extra faces)",
        "inconsistent_winding": f"{count} edges join faces whose normals point opposite ways; "
                                "in Edit Mode select all and use Mesh > Normals > Recalculate "
                                "Outside",
        "degenerate_faces": f"{count} faces have zero area; in Edit Mode select all and use "
                            "Mesh > Clean Up > Merge by Distance (or Degenerate Dissolve)",
        "zero_volume": "the mesh encloses no volume (it is flat); give it thickness (e.g. a "
                       "Solidify modifier, applied) or bake a closed solid",
        "non_finite": f"{count} vertices have NaN or infinite coordinates; fix or delete them "
                      "in Edit Mode",
        "empty": "the mesh has fewer than 4 faces; a closed solid needs at least a tetrahedron",
    }.get(problem, str(err))
    if proxy_hint and problem in PROXY_PROBLEMS:
        text += PROXY_HINT
    return MeshInputError(f"'{obj.name}': {text}", problem or "mesh", count)


#: A mesh is flat when its thinnest extent is below this fraction of its largest.
FLAT_RATIO = 1e-9


def check_flat(obj, vertices: np.ndarray) -> None:
    """A mesh with no thickness (all vertices in one plane) encloses no volume."""
    centred = vertices - vertices.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if len(sv) < 3 or sv[0] <= 0.0 or sv[2] <= FLAT_RATIO * sv[0]:
        raise MeshInputError(
            f"'{obj.name}' is flat: all vertices of its mesh lie in one plane (zero "
            "volume); give it thickness (e.g. a Solidify modifier, applied) or bake a closed "
            "solid",
            "zero_volume")


#: A scale component below this (absolute) counts as zero.
ZERO_SCALE = 1e-12
#: A start world matrix whose linear part has a determinant below this is singular.
SINGULAR_DETERMINANT = 1e-18


def frame_rate(obj, scene, settings) -> tuple[int, int, float]:
    """(first frame, last frame, frames per second) of the bake of ``obj``."""
    first, last = settings.frame_range(scene)
    if last <= first:
        where = ("the scene's frame range (Output Properties > Frame Range)"
                 if settings.use_scene_range else "Start/End under Elastic > Launch")
        raise BakeInputError(f"'{obj.name}': frame range {first}-{last} is empty: the end frame "
                             f"must be after the start frame; change {where}")
    fps = scene.render.fps / scene.render.fps_base
    if not finite([fps]) or fps <= 0.0:
        raise BakeInputError(f"Scene frame rate {fps:g} is not usable: set Output Properties "
                             "> Frame Rate")
    try:
        check_frames((last - first) / fps, fps, "Frame range",
                     KEYED_CHANNELS * BYTES_PER_KEYFRAME, limit=0)
    except ParameterError as err:
        raise BakeInputError(f"'{obj.name}': {err}") from None
    return first, last, fps


#: Blender's labels of the settings the cost estimate names.
COST_LABELS = {"mass": "Mass", "kappa": "Stiffness (kappa)", "damping": "Damping (R)"}


def check_cost(obj, inputs, memory_limit: float) -> float:
    """Refuse a bake whose estimated cost exceeds a limit (``elastic_anim.limits``): a contact
    too fast or too damped to integrate, too many steps, or more than ``memory_limit`` bytes
    (0: no limit) of keyframes, shape keys and steps. The messages are the command line's.
    Returns the estimated bytes."""
    try:
        radius = inputs.body.bounding_radius
        height = float((inputs.body.center_of_mass - inputs.plane_point) @ inputs.plane_normal)
        check_speed(radius, impact_speed(inputs.velocity, inputs.angular_velocity,
                                         inputs.gravity, radius, [height]), "Velocity")
        steps = check_dynamics(inputs.body.mass, inputs.body.bounding_radius,
                               [inputs.contact, *inputs.segments], inputs.air_drag,
                               inputs.duration, names=COST_LABELS)
        n_frames = len(inputs.frames)
        deform = bool(obj.elastic_anim.deform)
        need = bake_memory(n_frames, len(obj.data.vertices), deform, steps)
        what = f"{n_frames:,} frames" + (f" of {len(obj.data.vertices):,}-vertex shape keys" if deform else "")
        check_memory(need, "Memory Limit", what,
                     "shorten the frame range" + (", lower the mesh resolution or turn Squash "
                                                  "(Deform) off" if deform else ""), memory_limit or 0)
    except ParameterError as err:
        raise BakeInputError(f"'{obj.name}': {err}: set it under Elastic in the sidebar, or the "
                             "budgets in the add-on's preferences") from None
    return need


def check_total_memory(count: int, need: float, memory_limit: float) -> None:
    """Refuse ``count`` objects whose estimates add up to more than ``memory_limit`` bytes (a
    bake holds every object's result until it writes them all)."""
    try:
        check_memory(need, "Memory Limit", f"the {count} objects", "bake fewer objects at once",
                     memory_limit or 0)
    except ParameterError as err:
        raise BakeInputError(f"{err}: the budget is in the add-on's preferences") from None


def check_scene_transform(obj, scene) -> None:
    """The object's location and scale, and the scene gravity, are usable numbers."""
    if not finite(obj.scale) or not finite(obj.location):
        raise BakeInputError(f"'{obj.name}' has a location or scale that is not a number "
                             f"(NaN or infinite): type real values in Object Properties > "
                             "Transform")
    if any(abs(s) < ZERO_SCALE for s in obj.scale):
        raise BakeInputError(f"'{obj.name}' has a zero scale {tuple(obj.scale)}: give it a "
                             "non-zero scale (Object Properties > Transform)")
    if not finite(scene.gravity):
        raise BakeInputError("The scene gravity is not a number: set Scene Properties > Gravity")


def check_start_matrix(obj, basis0: np.ndarray, parent: np.ndarray, m0: np.ndarray) -> None:
    """The (4, 4) start basis, parent matrix and world matrix are finite and not singular."""
    if not (finite(basis0) and finite(parent) and finite(m0)):
        raise BakeInputError(
            f"'{obj.name}' has a transform that is not a number (NaN or infinite in its "
            "location, rotation or scale, or in its parent's): type real values in Object "
            "Properties > Transform")
    if abs(np.linalg.det(m0[:3, :3])) < SINGULAR_DETERMINANT:
        raise BakeInputError(f"'{obj.name}' (or its parent) is scaled to zero on some axis: "
                             "give it a non-zero scale")


def check_vertices(obj, local: np.ndarray) -> None:
    """(n, 3) mesh-local vertices are finite."""
    if not finite(local):
        bad = int((~np.isfinite(local).all(axis=1)).sum())
        raise MeshInputError(f"'{obj.name}': {bad} vertices have NaN or infinite coordinates; "
                             "fix or delete them in Edit Mode", "non_finite", bad)
