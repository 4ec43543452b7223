"""The RIGID force law of one member on one plane collider as one compiled call (numba).

A simulation, and every run of a refit, integrates one member, most often against one floor.
With the clip's face loops compiled (``clip_kernels``), what is left of an evaluation is the
Python around them: ``rigid_one``'s scalar law, the band's pose and clearance tests and the
centroid, some forty small calls (~35 us on this project's 2-core machine, against a 4 us
clip). Here the whole evaluation is one compiled function: quaternion to matrix, omega,
the pose against the plane, the band's clearance test, the clip sums, the centroid, the
push with its damping and relaxed Coulomb friction (``rigid_one.push`` itself, compiled in),
dq/dt and the torque: the same law term for term as ``rigid_one``
(``tests/engine/test_rigid_kernel.py`` holds the two equal to rounding).

It leaves to the Python law what changes the band or needs the whole mesh: a pose beyond the
band's clearance (``STATUS_REBUILD``: the Python clip rebuilds the band there) and a contact
forced on with nothing inside whose lowest vertex the band cannot vouch for (``STATUS_PYTHON``;
a ``TreeBand`` never can). A batch (the refit's lockstep members) is one call too, member by
member, and ``_fsal_step`` takes a whole DOPRI5 step in one call.

Shapes: y (13,) [x m, v m/s, q w,x,y,z, L kg m^2/s]; constants (9,) [kappa N/m^3, R N s/m,
mu, relax 1/s, 1/m 1/kg, air drag 1/s, g (3) m/s^2]; the band's arrays as ``DirectBand``'s.
"""

from __future__ import annotations

import math

import numpy as np

from .. import jit
from .. import rotation as rot
from . import clip_kernels
from .penetration import NO_BASE, NO_LEAVES, LocalClip, TreeClip
from .rigid_one import push as contact_push

#: Results of ``_rigid_plane``: the derivative is valid; the band must be rebuilt at this
#: pose first; this evaluation needs the Python law (contact on with nothing inside).
STATUS_OK, STATUS_REBUILD, STATUS_PYTHON = 0, 1, 2


def _band_clearance(h, b0, b1, b2, clearance):
    """Lower bound (m) on the height above the plane of every vertex left out of the band
    at the pose (h m, body-frame plane normal (b0, b1, b2)), -inf beyond the band's turns
    (``LocalClip._clearance``, ``TreeBand.moved``; ``clearance`` as ``_rigid_plane``'s)."""
    d0, d1, d2 = b0 - clearance[1], b1 - clearance[2], b2 - clearance[3]
    dn = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    turns = (clearance.shape[0] - 6) // 2
    if turns == 0:
        return clearance[4] - (abs(h - clearance[0]) + clearance[5] * dn)
    for t in range(turns):
        if dn <= clearance[6 + t]:
            return clearance[6 + turns + t] - max(0.0, clearance[0] - h)
    return -np.inf


def unit_quaternion(qw, qx, qy, qz):
    """(w, x, y, z) divided by its norm (``rotation.normalize``), as a 4-tuple."""
    s = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    return qw / s, qx / s, qy / s, qz / s


def rotation_matrix(qw, qx, qy, qz):
    """The rotation of a unit quaternion as a row-major 9-tuple (``rotation.to_matrix``'s
    matrix, the same arithmetic; kept in registers by the compiled callers)."""
    return (1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy),
            2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx),
            2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy))


def _rigid_plane(y, k, inv_inertia, clip_normal, push_normal, point, touching,
                 corners, data, base, vertices, leaves, radius, clearance, out):
    """Fill out (13,) with dY/dt at y; returns (status, V m^3). ``touching``: 1 contact
    terms on, 0 off, -1 where V > 0. The band: corners (F,3,3) m and data (F,8) of its faces
    (``FaceTree.face_data``' layout; a ``TreeBand``'s are the whole tree's, its leaf rows
    name the faces of its leaves) and base (16,) the whole-face sums of the faces deeper
    than it (``TreeBand.base``; zeros for a ``DirectBand``) and vertices (k,3) m its vertices
    (a ``DirectBand``'s: the lowest of them is the body's lowest while the clearance is
    positive; none for a ``TreeBand``), leaves (K,26) a ``TreeBand``'s leaf rows (none for a
    ``DirectBand``: ``clip_kernels.face_sums``). ``radius`` (m): nothing is
    inside above it. ``clearance`` (6 + 2T,) [h_ref m, nb_ref (3), margin m, R m, then for a
    fine band T turns and T clearances (m); T = 0 for the bound margin - |dh| - R |dn|]
    (``LocalClip._clearance``, ``TreeBand.moved``)."""
    qw, qx, qy, qz = unit_quaternion(y[6], y[7], y[8], y[9])
    m = rotation_matrix(qw, qx, qy, qz)
    r = np.empty((3, 3))
    r[0, 0], r[0, 1], r[0, 2] = m[0], m[1], m[2]
    r[1, 0], r[1, 1], r[1, 2] = m[3], m[4], m[5]
    r[2, 0], r[2, 1], r[2, 2] = m[6], m[7], m[8]
    ri = np.empty((3, 3))                       # R I^-1, then (R I^-1) R^T: 3x3 by hand
    for i in range(3):
        for j in range(3):
            ri[i, j] = r[i, 0] * inv_inertia[0, j] + r[i, 1] * inv_inertia[1, j] + r[i, 2] * inv_inertia[2, j]
    inv = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            inv[i, j] = ri[i, 0] * r[j, 0] + ri[i, 1] * r[j, 1] + ri[i, 2] * r[j, 2]
    w0 = inv[0, 0] * y[10] + inv[0, 1] * y[11] + inv[0, 2] * y[12]
    w1 = inv[1, 0] * y[10] + inv[1, 1] * y[11] + inv[1, 2] * y[12]
    w2 = inv[2, 0] * y[10] + inv[2, 1] * y[11] + inv[2, 2] * y[12]
    x0, x1, x2 = y[0], y[1], y[2]
    h = (x0 - point[0]) * clip_normal[0] + (x1 - point[1]) * clip_normal[1] + (x2 - point[2]) * clip_normal[2]
    nb = np.empty(3)
    for j in range(3):
        nb[j] = clip_normal[0] * r[0, j] + clip_normal[1] * r[1, j] + clip_normal[2] * r[2, j]
    volume = 0.0
    cx = cy = cz = 0.0
    # (also above the radius: a contact forced on there acts at the band's lowest vertex)
    clear = band_clearance(h, nb[0], nb[1], nb[2], clearance)
    if h < radius:
        if clear <= 0.0:
            return STATUS_REBUILD, 0.0
        sums = np.empty(4)
        for i in range(4):
            sums[i] = base[i] + h * (base[4 + 3 * i] * nb[0] + base[5 + 3 * i] * nb[1]
                                     + base[6 + 3 * i] * nb[2])
        clip_kernels.face_sums(leaves, corners, data, h, nb, sums)
        three_v = sums[3]
        if three_v > 0.0:                       # (an empty band sums to zero)
            volume = three_v / 3.0
            scale = 0.75 / three_v
            m0 = (sums[0] + three_v * h * nb[0]) * scale
            m1 = (sums[1] + three_v * h * nb[1]) * scale
            m2 = (sums[2] + three_v * h * nb[2]) * scale
            cx = x0 - h * clip_normal[0] + (r[0, 0] * m0 + r[0, 1] * m1 + r[0, 2] * m2)
            cy = x1 - h * clip_normal[1] + (r[1, 0] * m0 + r[1, 1] * m1 + r[1, 2] * m2)
            cz = x2 - h * clip_normal[2] + (r[2, 0] * m0 + r[2, 1] * m1 + r[2, 2] * m2)
    on = volume > 0.0 if touching < 0 else touching == 1
    if on and volume <= 0.0:
        # Nothing inside, the terms on: they act at the lowest vertex (the limit of the
        # centroid as V -> 0), the band's lowest when no vertex left out can be lower.
        best, low = -1, np.inf
        for i in range(vertices.shape[0]):
            s = vertices[i, 0] * nb[0] + vertices[i, 1] * nb[1] + vertices[i, 2] * nb[2] + h
            if s < low:
                best, low = i, s
        if best < 0 or not low < clear:
            return STATUS_PYTHON, 0.0
        p0, p1, p2 = vertices[best, 0], vertices[best, 1], vertices[best, 2]
        cx = x0 + (r[0, 0] * p0 + r[0, 1] * p1 + r[0, 2] * p2)
        cy = x1 + (r[1, 0] * p0 + r[1, 1] * p1 + r[1, 2] * p2)
        cz = x2 + (r[2, 0] * p0 + r[2, 1] * p1 + r[2, 2] * p2)
    ax, ay, az = cx - x0, cy - x1, cz - x2         # the push's arm (zero push where V = 0)
    fx, fy, fz = contact_push(k[0], k[1], k[2], k[3], k[4],
                              (push_normal[0], push_normal[1], push_normal[2]), volume,
                              (ax, ay, az), (y[3], y[4], y[5]), (w0, w1, w2), on,
                              ((inv[0, 0], inv[0, 1], inv[0, 2]), (inv[1, 0], inv[1, 1], inv[1, 2]),
                               (inv[2, 0], inv[2, 1], inv[2, 2])))
    if volume > 0.0 or on:
        tx, ty, tz = ay * fz - az * fy, az * fx - ax * fz, ax * fy - ay * fx
    else:
        tx = ty = tz = 0.0
    out[0], out[1], out[2] = y[3], y[4], y[5]
    out[3] = k[6] + fx * k[4] - k[5] * y[3]
    out[4] = k[7] + fy * k[4] - k[5] * y[4]
    out[5] = k[8] + fz * k[4] - k[5] * y[5]
    out[6] = 0.5 * (-w0 * qx - w1 * qy - w2 * qz)
    out[7] = 0.5 * (w0 * qw + w1 * qz - w2 * qy)
    out[8] = 0.5 * (-w0 * qz + w1 * qw + w2 * qx)
    out[9] = 0.5 * (w0 * qy - w1 * qx + w2 * qw)
    out[10], out[11], out[12] = tx, ty, tz
    return STATUS_OK, volume


def _rigid_plane_batch(Y, K, inv_inertia, clip_normal, push_normals, point, touching,
                       corners, data, base, vertices, leaves, radius, clearance, out, volumes):
    """``_rigid_plane`` for B members Y (B,13) with constants K (B,9) and push normals (B,3):
    out (B,13), volumes (B,) m^3; the contact terms switch for every member as member 0's
    do (``touching`` -1: where member 0's V > 0). Returns the first status that is not
    ``STATUS_OK`` (the batch is then left to the Python law), else ``STATUS_OK``."""
    flag = touching
    for b in range(Y.shape[0]):
        status, volume = _rigid_plane_one(Y[b], K[b], inv_inertia, clip_normal, push_normals[b], point,
                                          flag, corners, data, base, vertices, leaves, radius, clearance,
                                          out[b])
        if status != STATUS_OK:
            return status
        volumes[b] = volume
        if b == 0 and flag < 0:
            flag = 1 if volume > 0.0 else 0
    return STATUS_OK


def _fsal_step(a, e, Y, F, h, K, inv_inertia, clip_normal, push_normals, point, touching,
               corners, data, base, vertices, leaves, radius, clearance, Y_new, F_new, err, volumes):
    """One step of size h (s) of a first-same-as-last Runge-Kutta pair (a (s,s) its stage
    coefficients, lower triangle; e (s,) its error weights) from Y (B,13), F = dY/dt there,
    with the contact terms as ``touching`` says (1 on, as ``contact.ContactEquation`` has
    them; an argument, not a constant, so the law is compiled once for both): fills Y_new, F_new (its last
    stage), err (B,13) and the last stage's volumes (B,). ``integrator.rk_step``'s sums, in
    one call instead of one per stage. Returns the first status that is not ``STATUS_OK``
    (the step is then left to Python), else ``STATUS_OK``."""
    stages = a.shape[0]
    count, n = Y.shape
    k = np.empty((stages, count, n))
    k[0] = F
    stage = np.empty((count, n))
    for i in range(1, stages):
        for b in range(count):
            for c in range(n):
                acc = 0.0
                for j in range(i):
                    acc += a[i, j] * k[j, b, c]
                stage[b, c] = Y[b, c] + h * acc
        status = _rigid_plane_batch(stage, K, inv_inertia, clip_normal, push_normals, point, touching,
                                    corners, data, base, vertices, leaves, radius, clearance, k[i], volumes)
        if status != STATUS_OK:
            return status
    for b in range(count):
        for c in range(n):
            acc = 0.0
            for j in range(stages):
                acc += e[j] * k[j, b, c]
            err[b, c] = h * acc
            Y_new[b, c] = stage[b, c]
            F_new[b, c] = k[stages - 1, b, c]
    return STATUS_OK


if jit.ENABLED:
    contact_push = jit.compile_kernel(contact_push, inline=True)
    unit_quaternion = jit.compile_kernel(unit_quaternion, inline=True)
    rotation_matrix = jit.compile_kernel(rotation_matrix, inline=True)
    band_clearance = jit.compile_kernel(_band_clearance)
    _rigid_plane_one = jit.compile_kernel(_rigid_plane)
    _rigid_plane_batch = jit.compile_kernel(_rigid_plane_batch)
    rigid_plane_batch = _rigid_plane_batch
    fsal_step = jit.compile_kernel(_fsal_step)
else:
    band_clearance = _band_clearance
    rigid_plane_batch = fsal_step = None


def _own(array) -> np.ndarray:
    """A writable C-ordered float64 copy: every constant array the compiled law takes has
    this one type (a read-only or Fortran-ordered array would be another compiled signature,
    so another compile in the middle of a drag)."""
    return np.array(array, dtype=np.float64, order="C")


class CompiledPlaneLaw:
    """A ``RigidContactForce`` on one plane whose clipper is a ``LocalClip``, as one call of
    ``rigid_plane_batch`` (``of`` returns None for any other law, or without numba)."""

    def __init__(self, law, clipper):
        count = len(law.kappa)
        self.law, self.clipper = law, clipper
        self.constants = _own(np.column_stack([
            law.kappa, law.damping, law.friction, law.relax_rate,
            np.full(count, float(law.inv_mass)), np.full(count, float(law.air_drag_rate)),
            np.tile(np.asarray(law.gravity, dtype=np.float64), (count, 1))]))
        self.inv_inertia = _own(law.inv_inertia)
        self.clip_normal = _own(clipper.plane.normal)
        self.push_normals = _own(np.broadcast_to(law.normals[0], (count, 3)))
        self.point = _own(clipper.plane.point)
        self._band_id = None

    @staticmethod
    def of(law):
        if rigid_plane_batch is None or len(law.clippers) != 1 or law.normals[0] is None:
            return None
        clipper = law.clippers[0]
        # A TreeClip's batches walk the whole tree at every pose (no band): Python's.
        if type(clipper) is LocalClip or (type(clipper) is TreeClip and len(law.kappa) == 1):
            warm_up()
            return CompiledPlaneLaw(law, clipper)
        return None

    def _band(self):
        """The clipper's current band arrays (corners, data, base, vertices), with
        ``self.clearance`` refreshed after a rebuild; None before a ``TreeClip`` has built
        its first band."""
        c = self.clipper
        if self._band_id != c.rebuilds:
            band = c.compiled_band()
            if band is None:
                return None
            self.arrays, self.clearance = band
            self._band_id = c.rebuilds
        return self.arrays

    def __call__(self, Y: np.ndarray, touching: bool | None):
        """dY/dt (B,13) at Y (B,13), or None where the Python law must answer (the band is
        to be (re)built, or a contact forced on with nothing inside)."""
        band = self._band()
        if band is None:
            return None
        out = np.empty(Y.shape)
        volumes = np.empty(len(Y))
        status = rigid_plane_batch(np.ascontiguousarray(Y), self.constants, self.inv_inertia,
                                   self.clip_normal, self.push_normals, self.point,
                                   -1 if touching is None else int(bool(touching)), *band,
                                   self.clipper.mesh.bounding_radius, self.clearance, out, volumes)
        if status != STATUS_OK:
            return None
        self.law.volume = volumes
        return out

    def step(self, tableau, Y: np.ndarray, F: np.ndarray, h: float):
        """``integrator.rk_step`` of a first-same-as-last ``tableau`` with one error estimate,
        the contact terms on, in one compiled call: (Y_new, F_new, [err]), or None where a
        stage needs the Python law (the step is then taken by ``rk_step``)."""
        a, e = coefficients(tableau)
        Y_new, F_new, err = np.empty(Y.shape), np.empty(Y.shape), np.empty(Y.shape)
        volumes = np.empty(len(Y))
        for attempt in range(2):
            band = self._band()
            if band is None:
                return None
            status = fsal_step(a, e, np.ascontiguousarray(Y), np.ascontiguousarray(F), float(h),
                               self.constants, self.inv_inertia, self.clip_normal, self.push_normals,
                               self.point, 1, *band, self.clipper.mesh.bounding_radius, self.clearance,
                               Y_new, F_new, err, volumes)
            if status == STATUS_OK:
                self.law.volume = volumes
                return Y_new, F_new, [err]
            if status != STATUS_REBUILD or len(Y) > 1 or attempt:
                return None
            # A stage left the band: rebuild it at the step's start (a band is exact at any
            # pose within its clearance), reaching this step's motion (a TreeBand's own margin
            # is a small fraction of the size), and take the step again.
            q = Y[0, 6:10] / np.sqrt(Y[0, 6:10] @ Y[0, 6:10])
            reach = STEP_REACH * step_reach(Y[0], F[0], h, self.clipper.mesh.bounding_radius)
            self.clipper.rebuild(rot.to_matrix(q.tolist()), Y[0, 0:3], reach)
        return None


#: A TreeBand rebuilt for a step reaches this many times ``step_reach``'s first-order bound
#: (the stages' own velocities and turns differ from the start's, and the band then serves
#: the next steps too). The 196608-face blob's first 300 frames (26 contacts, this machine,
#: noisy): Python steps on every band exit 3.27-3.32 s (609 Python steps, 512 rebuilds);
#: 2x 1.82-1.97 s (155, 556); 4x 1.70-1.86 s (155, 303); 8x was slower over 1000 frames.
STEP_REACH = 4.0


def step_reach(y: np.ndarray, f: np.ndarray, h: float, radius: float) -> float:
    """First-order bound (m) on how far any vertex moves over a step of h (s) from state y
    (13,) with dy/dt f (13,): |v| h + |a| h^2 / 2 for the centre and R |omega| h for the
    turn (|omega| = 2 |dq/dt| for a unit quaternion)."""
    speed = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
    accel = math.sqrt(f[3] * f[3] + f[4] * f[4] + f[5] * f[5])
    qdot = math.sqrt(f[6] * f[6] + f[7] * f[7] + f[8] * f[8] + f[9] * f[9])
    qnorm = math.sqrt(y[6] * y[6] + y[7] * y[7] + y[8] * y[8] + y[9] * y[9])
    return speed * h + 0.5 * accel * h * h + radius * 2.0 * qdot / qnorm * h


_TABLES = {}


def coefficients(tableau):
    """(a (s,s) lower-triangular stage coefficients, e (s,) error weights) of a tableau."""
    if tableau.name not in _TABLES:
        s = tableau.stages
        a = np.zeros((s, s))
        for i, row in enumerate(tableau.rows):
            a[i, :len(row)] = row
        _TABLES[tableau.name] = (a, np.ascontiguousarray(tableau.errors[0], dtype=np.float64))
    return _TABLES[tableau.name]


#: [done, then the sample arguments it used (``sample_arguments``)].
_warm = [False]


def warm_up() -> None:
    """Compile (the first run on a machine, several seconds) or load from numba's cache (~0.3 s,
    the first call in a process) every compiled loop once per process, called on arguments of the
    types the engine passes: the first contact of a bake pays it, not a refit in the middle of
    a drag (a lockstep batch or a Python fallback would otherwise compile its own loop then).
    A large mesh's tree walks (``clip_kernels.tree_lowest``, ``tree_band``) are left to its
    first bake: every process would pay ~50 ms to load them, and a fresh install 1.4 s to
    compile them, for meshes that mostly never need them."""
    if _warm[0] or rigid_plane_batch is None or not jit.loads_ahead():
        return
    _warm[0] = True
    from .clip_faces import DirectBand, FaceSet
    corners = np.array([[-0.25, -0.25, -0.25], [0.75, -0.25, -0.25], [-0.25, 0.75, -0.25], [-0.25, -0.25, 0.75]])
    band = DirectBand(FaceSet(corners, np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])), np.arange(4))
    nb = np.array([0.0, 0.0, -1.0])
    band.pose_sums(0.1, nb)
    band.sums_batch(np.ascontiguousarray(band.vertices @ nb + 0.1)[None], np.array([0.1]), nb[None])
    face_corners, data = band.corner_data
    clip_kernels.face_sums(NO_LEAVES, face_corners, data, 0.1, nb, np.zeros(4))
    clip_kernels.clearances(band.vertices @ nb + 0.1, np.ones(4), 0.1, 0.05, 1.0, np.ones(4), np.empty(4))
    y = np.array([[0.0, 0.0, 0.1, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
    constants = np.array([[1e4, 1.0, 0.5, 10.0, 1.0, 0.0, 0.0, 0.0, -9.81]])
    args = (constants, np.eye(3), -nb, np.array([[0.0, 0.0, 1.0]]), np.zeros(3))
    band_args = (face_corners, data, NO_BASE, band.vertices, NO_LEAVES, 1.0, np.array([0.1, *nb, 0.5, 1.0]))
    out = np.empty((1, 13))
    rigid_plane_batch(y, *args, -1, *band_args, out, np.empty(1))
    from .tableaus import DOPRI5
    fsal_step(*coefficients(DOPRI5), y, out, 1e-4, *args, 1, *band_args, np.empty((1, 13)),
              np.empty((1, 13)), np.empty((1, 13)), np.empty(1))
    _warm[1:] = [(coefficients(DOPRI5), args, band_args, y, out)]


def sample_arguments():
    """The arguments ``warm_up`` called the loops with (after it ran; None without numba):
    (tableau coefficients (a, e), the law's args, the band's args, y (1,13), dY/dt (1,13)),
    for the loops built on these (``contact_kernel.warm_up``)."""
    warm_up()
    return _warm[1] if len(_warm) > 1 else None
