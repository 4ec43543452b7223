# SPDX-License-Identifier: GPL-3.0-or-later
"""The bake as three steps: gather inputs from Blender, run the engine, write the result.

``gather`` only reads Blender data, ``simulate`` only calls the engine, ``write`` only writes
Blender data (and is the only step that changes the object). A failure in the first two leaves
the object exactly as it was; ``write`` builds the new action completely before it assigns it.
Later capabilities (BEM shape keys, marker Empties) add their own write steps after the keys.
The per-bounce constants ``Object.elastic_anim.segments`` are part of the inputs (entry j
applies from contact j on; see ``segments.engine_segments``).
"""

from __future__ import annotations

import dataclasses

import bpy
import numpy as np

from ..elastic_anim.dynamics import PlaneCollider
from ..elastic_anim.dynamics import ContactParams
from ..elastic_anim.errors import CancelledError, MeshError
from ..elastic_anim.mesh import ElasticBody

from ..elastic_anim.dynamics import simulate as engine_simulate
from . import bpy_io, collider, markers, segments, state, transform
from .collider import BakeInputError

ACTION_PREFIX = "EA "
#: A body may start touching the floor, but not sunk deeper than this fraction of its radius.
START_DEPTH_LIMIT = 0.02


@dataclasses.dataclass
class BakeInputs:
    """Everything the engine needs, as plain arrays (SI units, world space)."""

    object_name: str
    frames: np.ndarray           # (k,) int frame numbers, first..last inclusive
    times: np.ndarray            # (k,) s, frame_start is t = 0
    fps: float
    matrix_world: np.ndarray     # (4, 4) initial world matrix M0
    parent: np.ndarray           # (4, 4) P with matrix_world = P . matrix_basis
    scale: np.ndarray            # (3,) object scale, kept constant
    reference_quat: np.ndarray   # (4,) quaternion of the initial basis rotation
    body: ElasticBody
    plane_point: np.ndarray      # (3,)
    plane_normal: np.ndarray     # (3,) unit
    gravity: np.ndarray          # (3,) m/s^2
    velocity: np.ndarray         # (3,) m/s
    angular_velocity: np.ndarray  # (3,) rad/s
    contact: ContactParams
    air_drag: float
    segments: list = dataclasses.field(default_factory=list)   # ContactParams per contact

    @property
    def duration(self) -> float:
        return float(self.times[-1])


@dataclasses.dataclass
class BakeResult:
    """Engine output sampled at the frames."""

    trajectory: object           # the engine's Trajectory
    positions: np.ndarray        # (k, 3) centre of mass, m
    orientations: np.ndarray     # (k, 4) w, x, y, z about the centre of mass
    in_contact: np.ndarray       # (k,) bool


def parent_matrix(obj: bpy.types.Object, basis: np.ndarray) -> np.ndarray:
    """(4, 4) ``P`` with ``matrix_world = P . matrix_basis`` (held fixed over the bake).

    For no parent or an object parent it is built from the parent's world matrix and the
    parent inverse, independent of the object's own (possibly baked) pose; for other parent
    types (bones, vertices) it is taken from the current world matrix. Constraints are not
    part of the model.
    """
    if obj.parent is None:
        return np.eye(4)
    if obj.parent_type == 'OBJECT':
        return (bpy_io.matrix_to_numpy(obj.parent.matrix_world)
                @ bpy_io.matrix_to_numpy(obj.matrix_parent_inverse))
    return bpy_io.matrix_to_numpy(obj.matrix_world) @ np.linalg.inv(basis)


#: Meshes with more vertices than this are refused (the squash and the proxy would take hours
#: and the memory of a workstation). A module constant so a studio (or a test) can change it.
MAX_VERTICES = 2_000_000

_ARTICLE = {'EMPTY': "an Empty", 'CURVE': "a Curve", 'SURFACE': "a Surface", 'META': "a Metaball",
            'FONT': "a Text", 'ARMATURE': "an Armature", 'LATTICE': "a Lattice",
            'CAMERA': "a Camera", 'LIGHT': "a Light", 'GPENCIL': "a Grease Pencil",
            'GREASEPENCIL': "a Grease Pencil", 'CURVES': "a Curves (hair)",
            'POINTCLOUD': "a Point Cloud", 'VOLUME': "a Volume", 'SPEAKER': "a Speaker",
            'LIGHT_PROBE': "a Light Probe"}


class MeshInputError(BakeInputError):
    """The mesh is not a closed solid; ``problem`` and ``count`` as in the engine's MeshError."""

    def __init__(self, message: str, problem: str, count: int = 0):
        super().__init__(message)
        self.problem = problem
        self.count = count


def _finite(values) -> bool:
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
        if not _finite([value]) or value <= 0.0:
            bad(label, value, "a number greater than 0")
    for label, value in (("Damping (R)", s.damping), ("Air Drag", s.air_drag)):
        if not _finite([value]) or value < 0.0:
            bad(label, value, "0 or more")
    for label, value in (("Velocity", s.initial_velocity), ("Spin", s.initial_angular_velocity)):
        if not _finite(value):
            raise BakeInputError(f"{where}: the launch {label} {tuple(value)} is not a number: "
                                 "type real numbers under Elastic > Launch")
    for j, seg in enumerate(s.segments):
        if not seg.custom:
            continue
        if not _finite([seg.kappa]) or seg.kappa <= 0.0:
            bad(f"Bounce {j} Stiffness", seg.kappa, "greater than 0", "Elastic > Direct")
        if not _finite([seg.damping]) or seg.damping < 0.0:
            bad(f"Bounce {j} Damping", seg.damping, "0 or more", "Elastic > Direct")
    if s.deform:
        if not _finite([s.youngs_modulus]) or s.youngs_modulus <= 0.0:
            bad("Young's Modulus", s.youngs_modulus, "greater than 0", "Elastic > Squash")
        if not _finite([s.poisson_ratio]) or not 0.0 <= s.poisson_ratio < 0.5:
            bad("Poisson's Ratio", s.poisson_ratio, "within 0 .. 0.4999", "Elastic > Squash")


def _mesh_error(obj, err) -> MeshInputError:
    """The engine's MeshError as a message saying what to do in Blender."""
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
    return MeshInputError(f"'{obj.name}': {text}", problem or "mesh", count)


def _check_flat(obj, vertices: np.ndarray) -> None:
    """A mesh with no thickness (all vertices in one plane) encloses no volume."""
    centred = vertices - vertices.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if len(sv) < 3 or sv[0] <= 0.0 or sv[2] <= 1e-9 * sv[0]:
        raise MeshInputError(
            f"'{obj.name}' is flat: all vertices of its mesh lie in one plane (zero "
            "volume); give it thickness (e.g. a Solidify modifier, applied) or bake a closed "
            "solid",
            "zero_volume")


def gather(context, obj: bpy.types.Object, warnings: list | None = None) -> BakeInputs:
    """Read the object, its settings and the scene (changes nothing).

    Raises:
        BakeInputError: a setting or object that cannot be baked (``MeshInputError``: the
            mesh is not a closed solid); the message names the object and says what to do.
    """
    check_object(obj)
    settings = obj.elastic_anim
    scene = context.scene
    first, last = settings.frame_range(scene)
    if last <= first:
        where = ("the scene's frame range (Output Properties > Frame Range)"
                 if settings.use_scene_range else "Start/End under Elastic > Launch")
        raise BakeInputError(f"'{obj.name}': frame range {first}-{last} is empty: the end frame "
                             f"must be after the start frame; change {where}")
    fps = scene.render.fps / scene.render.fps_base
    if not _finite([fps]) or fps <= 0.0:
        raise BakeInputError(f"Scene frame rate {fps:g} is not usable: set Output Properties "
                             "> Frame Rate")
    frames = np.arange(first, last + 1)
    times = (frames - first) / fps
    if not _finite(obj.scale) or not _finite(obj.location):
        raise BakeInputError(f"'{obj.name}' has a location or scale that is not a number "
                             f"(NaN or infinite): type real values in Object Properties > "
                             "Transform")
    if any(abs(s) < 1e-12 for s in obj.scale):
        raise BakeInputError(f"'{obj.name}' has a zero scale {tuple(obj.scale)}: give it a "
                             "non-zero scale (Object Properties > Transform)")
    if not _finite(scene.gravity):
        raise BakeInputError("The scene gravity is not a number: set Scene Properties > Gravity")

    if obj.mode == 'EDIT':
        obj.update_from_editmode()       # bake what the artist sees in Edit Mode
    context.view_layer.update()
    basis_now = bpy_io.matrix_to_numpy(obj.matrix_basis)
    parent = parent_matrix(obj, basis_now)
    if state.is_live(obj):
        # Rebake: start from the pose recorded before the first bake, not a baked frame.
        basis0 = state.original_basis(obj)
    else:
        basis0 = basis_now
    m0 = parent @ basis0
    if not (_finite(basis0) and _finite(parent) and _finite(m0)):
        raise BakeInputError(
            f"'{obj.name}' has a transform that is not a number (NaN or infinite in its "
            "location, rotation or scale, or in its parent's): type real values in Object "
            "Properties > Transform")
    if abs(np.linalg.det(m0[:3, :3])) < 1e-18:
        raise BakeInputError(f"'{obj.name}' (or its parent) is scaled to zero on some axis: "
                             "give it a non-zero scale")
    local = bpy_io.mesh_vertices(obj.data)
    if not _finite(local):
        bad = int((~np.isfinite(local).all(axis=1)).sum())
        raise MeshInputError(f"'{obj.name}': {bad} vertices have NaN or infinite coordinates; "
                             "fix or delete them in Edit Mode", "non_finite", bad)
    vertices = bpy_io.transform_points(m0, local)
    _check_flat(obj, vertices)
    faces = bpy_io.mesh_triangles(obj.data)
    try:
        body = ElasticBody(vertices, faces, mass=float(settings.mass))
    except MeshError as err:
        raise _mesh_error(obj, err) from None
    point, normal = collider.floor_plane(settings, body.center_of_mass, obj, scene, warnings)
    depth = -float(((vertices - point) @ normal).min())
    if depth > START_DEPTH_LIMIT * body.bounding_radius:
        raise BakeInputError(
            f"'{obj.name}' starts {depth:.3g} m inside the floor; move it above the floor "
            "at the first frame of the range")
    gravity = np.array(scene.gravity, dtype=np.float64) if scene.use_gravity else np.zeros(3)
    rot0 = basis0[:3, :3] / np.asarray(obj.scale, dtype=np.float64)[None, :]
    reference = transform.matrix_to_quat(transform.nearest_rotation(rot0[None]))[0]
    return BakeInputs(
        object_name=obj.name, frames=frames, times=times, fps=fps, matrix_world=m0,
        parent=parent, scale=np.array(obj.scale, dtype=np.float64), reference_quat=reference,
        body=body, plane_point=point, plane_normal=normal, gravity=gravity,
        velocity=np.array(settings.initial_velocity, dtype=np.float64),
        angular_velocity=np.array(settings.initial_angular_velocity, dtype=np.float64),
        contact=ContactParams(kappa=float(settings.kappa), damping=float(settings.damping)),
        air_drag=float(settings.air_drag), segments=segments.engine_segments(settings))


def simulate(inputs: BakeInputs, progress=None) -> BakeResult:
    """Run equation (1) over the frame range and sample it at every frame.

    A rebake from bit-identical inputs (only squash settings changed, or nothing) reuses the
    last bake's trajectory instead of integrating again."""
    traj = markers.last_trajectory(inputs.object_name, inputs)
    if traj is not None:
        if progress is not None and progress(1.0):
            raise CancelledError("bake cancelled")
        return _sampled(traj, inputs)
    traj = engine_simulate(
        inputs.body,
        colliders=[PlaneCollider(point=inputs.plane_point, normal=inputs.plane_normal)],
        gravity=inputs.gravity,
        position=inputs.body.center_of_mass,
        velocity=inputs.velocity,
        orientation=(1.0, 0.0, 0.0, 0.0),
        angular_velocity=inputs.angular_velocity,
        contact=inputs.contact,
        segments=inputs.segments,
        air_drag=inputs.air_drag,
        duration=inputs.duration,
        progress=progress)
    return _sampled(traj, inputs)


def _sampled(traj, inputs: BakeInputs) -> BakeResult:
    positions, orientations, in_contact = traj.sample(inputs.times)
    return BakeResult(trajectory=traj, positions=np.asarray(positions, dtype=np.float64),
                      orientations=np.asarray(orientations, dtype=np.float64),
                      in_contact=np.asarray(in_contact, dtype=bool))


def write(obj: bpy.types.Object, inputs: BakeInputs, result: BakeResult) -> None:
    """Key location and rotation_quaternion on every frame into a new action of our own.

    The previous bake's action (if any) is replaced; the pre-bake record is kept from the
    first bake so Clear always goes back to the artist's own state.
    """
    location, quats = transform.basis_channels(
        inputs.matrix_world, inputs.parent, inputs.scale, inputs.body.center_of_mass,
        result.positions, result.orientations, inputs.reference_quat)
    name = ACTION_PREFIX + obj.name
    writer = bpy_io.ActionWriter(obj, name)
    try:
        for i in range(3):
            bpy_io.write_keys(writer.fcurve("location", i), inputs.frames, location[:, i])
        for i in range(4):
            bpy_io.write_keys(writer.fcurve("rotation_quaternion", i), inputs.frames, quats[:, i])
        if not state.is_live(obj):
            state.save(obj)
            state.note_enabled(obj)
        state.apply(obj, writer, location[0], quats[0])
    except BaseException:
        writer.discard()
        raise
    if writer.action.name != name and bpy.data.actions.get(name) is None:
        writer.action.name = name
        obj.elastic_anim.bake.action_name = writer.action.name
    record = obj.elastic_anim.bake
    record.frame_start = int(inputs.frames[0])
    record.frame_end = int(inputs.frames[-1])
    record.contacts = len(result.trajectory.contacts)
    obj.elastic_anim.enabled = True
    floor = obj.elastic_anim.collider
    record[collider.FLOOR_RECORD] = floor.name if floor is not None else ""
    markers.write(obj, inputs, result)    # marker Empties, path curve, per-bounce data
