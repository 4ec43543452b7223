"""Volume-keeping correction of a squashed surface (large squash of a near-incompressible body).

The linear (small-strain) squash keeps the volume only to first order: a ball pressed by a
depth d loses a volume that grows like d^3 (-7 % at d = 0.47 R, nu = 0.49). For
near-incompressible materials this module adds, per frame, a correction

    delta_i = (a h_i / H + b (h_i / H)^2) n_i + s

to the displaced surface: ``h_i`` the height of vertex i above the contact plane(s) (0 on the
contact patch, so the patch stays on the floor), ``H`` the largest height, ``n_i`` the
area-weighted vertex normal of the displaced surface, ``s`` a translation along the floor.
The two scalars (a, b) are found by Newton's method so that the enclosed volume equals the
rest volume and the centroid's height above the floor equals that of the rest shape; ``s``
then puts the centroid's position along the floor back (moving every vertex along the floor
keeps the patch on it). The result keeps the centre of mass of the rigid phase and the
contact patch exactly, and the orientation (a field along the normals plus a translation has
no volume-mean rotation, (1 / 2V) ∫ n × delta dS = 0); the rest of the surface swells a
little (no vertex is moved below the floor).
"""

from __future__ import annotations

import numpy as np

from ..errors import ParameterError, SimulationError
from ..mesh import mass_properties
from .geometry import as_mesh, vertex_normals
from .solver import check_field

#: correct the volume only from this Poisson's ratio up (below it, the elastic volume change
#: is the physics and is kept)
VOLUME_NU_MIN = 0.49
#: Newton iterations and relative tolerance on volume and centroid height
NEWTON_ITERATIONS = 30
NEWTON_TOL = 1e-12
#: finite-difference step of the Newton Jacobian (in units of the body height H)
JACOBIAN_STEP = 1e-7
#: bound on |a + b h / H|: a vertex moves along its normal by less than this times its height
#: above the floor, so nothing is pushed through it (and a larger change is no correction)
MAX_CORRECTION = 0.9


def _volume_centroid(x: np.ndarray, f: np.ndarray) -> tuple[float, np.ndarray]:
    """Enclosed volume [m^3] and its centroid (3,) [m] of a closed surface (signed tetrahedra,
    as :func:`elastic_anim.mesh.mass_properties` without the second moments)."""
    origin = x[0]
    a, b, c = x[f[:, 0]] - origin, x[f[:, 1]] - origin, x[f[:, 2]] - origin
    det = np.einsum("ij,ij->i", a, np.cross(b, c))
    vol = det.sum() / 6.0
    return float(vol), (det @ (a + b + c)) / 24.0 / vol + origin


def _check_planes(plane_point, plane_normal) -> tuple[np.ndarray, np.ndarray]:
    """(k, 3) plane points [m] and unit normals from (3,) or (k, 3) inputs."""
    p = np.atleast_2d(np.asarray(plane_point, dtype=np.float64))
    nrm = np.atleast_2d(np.asarray(plane_normal, dtype=np.float64))
    if p.ndim != 2 or p.shape[1] != 3 or nrm.shape != p.shape or len(p) == 0:
        raise ParameterError("plane_point", "plane_point and plane_normal must be (3,) or (k, 3)")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(nrm))):
        raise ParameterError("plane_normal", "contains non-finite values")
    length = np.linalg.norm(nrm, axis=1)
    if np.any(length < 1e-12):
        raise ParameterError("plane_normal", "must be a non-zero vector")
    return p, nrm / length[:, None]


def keep_volume(rest_vertices, faces, displaced_vertices, plane_point, plane_normal,
                contact=None) -> np.ndarray:
    """Corrected displacements (n, 3) [m] of a squashed closed surface (see the module doc).

    Args:
        rest_vertices: (n, 3) undeformed surface [m] (any rigid pose; same frame as below).
        faces: (F, 3) outward triangles of the closed surface.
        displaced_vertices: (n, 3) squashed surface [m], the contact patch on the plane(s).
        plane_point, plane_normal: (3,) or (k, 3); normals point out of the collider(s).
        contact: optional (n,) bool mask of the vertices on the contact patch; they are not
            moved along the normal (default: the vertices within 1e-9 of the body height of
            a plane or below it).

    Returns:
        (n, 3) displacements from ``rest_vertices`` to the corrected surface [m]: the volume
        equals the rest volume and the centroid the rest centroid (to 1e-12 relative), the
        contact vertices only slide along the floor.

    Raises:
        ParameterError on bad shapes / non-finite input, MeshError on a bad surface,
        SimulationError when no small correction restores the volume.
    """
    rest, f = as_mesh(rest_vertices, faces)
    n = len(rest)
    x = check_field(displaced_vertices, n, "displaced_vertices")
    points, normals = _check_planes(plane_point, plane_normal)
    heights = x @ normals.T - np.einsum("kd,kd->k", points, normals)[None, :]    # (n, k)
    h = np.clip(heights.min(axis=1), 0.0, None)
    big = float(h.max())
    if big <= 0.0:
        raise ParameterError("displaced_vertices", "no vertex is above the plane(s)")
    if contact is not None:
        mask = np.asarray(contact, dtype=bool)
        if mask.shape != (n,):
            raise ParameterError("contact", f"expected shape ({n},), got {mask.shape}")
        h = np.where(mask, 0.0, h)
    else:
        h = np.where(h <= 1e-9 * big, 0.0, h)
    v0, c0, _ = mass_properties(rest, f)
    axis = normals.mean(axis=0)
    axis /= np.linalg.norm(axis)
    target = np.array([1.0, float(c0 @ axis) / big])
    nrm = vertex_normals(x, f)
    w1 = (h / big)[:, None] * nrm
    w2 = (h / big)[:, None] ** 2 * nrm

    def residual(ab: np.ndarray) -> np.ndarray:
        vol, c = _volume_centroid(x + big * (ab[0] * w1 + ab[1] * w2), f)
        return np.array([vol / v0, float(c @ axis) / big]) - target

    ab = np.zeros(2)
    r = residual(ab)
    for _ in range(NEWTON_ITERATIONS):
        if np.abs(r).max() < NEWTON_TOL:
            break
        jac = np.empty((2, 2))
        for j in range(2):
            step = np.zeros(2)
            step[j] = JACOBIAN_STEP
            jac[:, j] = (residual(ab + step) - residual(ab - step)) / (2 * JACOBIAN_STEP)
        try:
            ab = ab - np.linalg.solve(jac, r)
        except np.linalg.LinAlgError:
            raise SimulationError("the volume correction is singular for this shape") from None
        r = residual(ab)
    if not np.all(np.isfinite(ab)) or np.abs(r).max() > 1e3 * NEWTON_TOL \
            or np.abs(ab[0] + ab[1] * h / big).max() > MAX_CORRECTION:
        raise SimulationError("the volume of the squashed surface cannot be restored by a "
                              "small correction (squash too deep?)")
    corrected = x + big * (ab[0] * w1 + ab[1] * w2)
    c = _volume_centroid(corrected, f)[1]
    shift = c0 - c
    # translate only along the floor: remove the components along every plane normal
    basis, sing, _ = np.linalg.svd(normals.T)
    along = basis[:, np.flatnonzero(np.append(sing, np.zeros(3 - len(sing)))[:3] < 1e-9)]
    corrected += along @ (along.T @ shift)
    return corrected - rest
