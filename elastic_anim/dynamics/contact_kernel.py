"""A contact's plain steps as one compiled call (numba): the loop of
``contact.integrate_contact`` for the compiled RIGID law on one plane (``rigid_kernel``).

With the law and a whole DOPRI5 step compiled, what is left of a step in Python is the loop
around it: the error norm, the step-size control, the quaternions' normalisation, the lowest
height against the band and the recording, about 100 us a step on this project's 2-core
machine against a 25 us compiled step. ``_advance`` runs that loop, the same decisions in
the same order as the Python loop, for as long as every step is a plain one, and stops
*before* a step that needs Python, which then takes that one step itself (the step is
deterministic, so redoing it gives the same result):

* ``STOP_END``: the step would end the contact (``contact.locate_end``);
* ``STOP_SUNK``: the centre of mass would be below the plane (the error is raised in Python);
* ``STOP_STEP``: a stage needs the Python law (a band rebuild, an unvouched lowest vertex);
* ``STOP_CHUNK``: ``capacity`` steps were accepted or ``tries`` were taken (Python checks
  the wall clock, stores the record and calls again); ``STOP_END_TIME``: t reached t_end.

Shapes: Y, F (B,13) (member 0 controls the steps and the end); tol (13,) the absolute
tolerances of each component; the law's and band's arrays as ``rigid_kernel``'s.
"""

from __future__ import annotations

import math

import numpy as np

from .. import jit
from . import clip_kernels, rigid_kernel
from .clip_tree import LEAF_GROUP
from .integrator import ERROR_FLOOR, MAX_FACTOR, MIN_FACTOR, NONFINITE_FACTOR, SAFETY, cubic_basis, quintic_basis
from .penetration import LocalClip, TreeClip

STOP_END_TIME, STOP_CHUNK, STOP_END, STOP_SUNK, STOP_STEP = 0, 1, 2, 3, 4
#: Accepted steps per call at most: the record's buffers (then Python checks the clock).
CAPACITY = 64
#: Slots of ``_advance``'s ``clock`` (in and out): t s, h s, the latest step end needed
#: ``t_needed`` s, the first accepted step s (0: none yet), member 0's peak volume m^3,
#: penetrated (0/1), the last try rejected (0/1), hold (0/1: an accepted step right after a
#: rejected try does not grow, ``integrator.grow_factor``); out only: steps taken (accepted,
#: rejected, and the one a ``STOP_END`` or ``STOP_SUNK`` leaves to Python), steps accepted.
T, H, T_NEEDED, FIRST_STEP, PEAK_VOLUME, PENETRATED, REJECTED, HOLD, TAKEN, ACCEPTED = range(10)
#: The error norm divides the squares' sum by the PAPER state's size (``contact.rigid_error_norm``).
NORM_COUNT = 10.0


def _lowest_height(y, point, normal, vertices, all_vertices, clearance, tree):
    """Height (m) above the plane of member 0's lowest vertex at y (13,), its quaternion
    normalised: for a ``FaceTree`` mesh (``tree``, ``FaceTree.walk_arrays``) the tree's
    walk (``TreeClip.lowest_height``), else the band's lowest while it is below the band's
    clearance, else the whole mesh's (``LocalClip.lowest_height``)."""
    qw, qx, qy, qz = rigid_kernel.unit_quaternion(y[6], y[7], y[8], y[9])
    # the plane normal in the body frame: normal . R
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rigid_kernel.rotation_matrix(qw, qx, qy, qz)
    n0, n1, n2 = normal[0], normal[1], normal[2]
    b0, b1, b2 = n0 * r00 + n1 * r10 + n2 * r20, n0 * r01 + n1 * r11 + n2 * r21, n0 * r02 + n1 * r12 + n2 * r22
    h = (y[0] - point[0]) * n0 + (y[1] - point[1]) * n1 + (y[2] - point[2]) * n2
    if tree[0].shape[0] > 0:
        return clip_kernels.tree_lowest(tree[0], tree[1], tree[2], tree[3], tree[4], tree[5], tree[6],
                                        tree[7], LEAF_GROUP, tree[8], h, b0, b1, b2)[0]
    if vertices.shape[0] > 0:
        low = np.inf
        for i in range(vertices.shape[0]):
            s = vertices[i, 0] * b0 + vertices[i, 1] * b1 + vertices[i, 2] * b2
            low = min(low, s)
        if h + low < rigid_kernel.band_clearance(h, b0, b1, b2, clearance):
            return h + low
    low = np.inf
    for i in range(all_vertices.shape[0]):
        s = all_vertices[i, 0] * b0 + all_vertices[i, 1] * b1 + all_vertices[i, 2] * b2
        low = min(low, s)
    return h + low


def _end_height(s, h, y0, f0, y1, f1, point, normal, vertices, all_vertices, clearance, tree, y):
    """Member 0's lowest height (m, ``_lowest_height``) at the fraction s of a step of h (s)
    from y0, f0 to y1, f1 (13,): the position on the step's quintic Hermite
    (``integrator.hermite_quintic``), the quaternion on its cubic (``hermite_cubic``), the
    same products in the same order; y (13,) is scratch."""
    h00, h10, h20, h01, h11, h21 = quintic_basis(s)
    for c in range(3):
        y[c] = (h00 * y0[c] + h * h10 * y0[3 + c] + h * h * h20 * f0[3 + c] + h01 * y1[c]
                + h * h11 * y1[3 + c] + h * h * h21 * f1[3 + c])
    b0, b1, b2, b3 = cubic_basis(s)
    for c in range(6, 10):
        y[c] = b0 * y0[c] + b1 * h * f0[c] + b2 * y1[c] + b3 * h * f1[c]
    return _lowest_height(y, point, normal, vertices, all_vertices, clearance, tree)


def _advance(a, e, exponent, tol, t_end, h_max, tries, Y, F, clock, K, inv_inertia, clip_normal,
             push_normals, point, corners, data, base, vertices, leaves, all_vertices, radius,
             clearance, tree, Y_new, F_new, err, volumes, ts, ys, fs):
    """Plain steps of a contact from (Y, F) at ``clock[T]`` with next step ``clock[H]``,
    the contact terms on: Y and F are advanced in place, ``clock`` updated, member 0's
    accepted step ends written to ts (k,), ys, fs (k,13); returns the ``STOP_*`` that ended
    the run. ``a``, ``e``: the tableau (``rigid_kernel._fsal_step``), ``exponent`` its
    step-control exponent; at most ``tries`` steps and ``ts``' length accepted ones. The
    lowest height of each step is the band's and the mesh's (all_vertices (n,3) m), or the
    face tree's walk (``tree``: ``FaceTree.walk_arrays``, or ``NO_TREE``)."""
    count, n = Y.shape
    t, h = clock[T], clock[H]
    t_needed, first_step, peak = clock[T_NEEDED], clock[FIRST_STEP], clock[PEAK_VOLUME]
    penetrated = clock[PENETRATED] > 0.0
    rejected, hold = clock[REJECTED] > 0.0, clock[HOLD] > 0.0
    taken = accepted = 0
    stop = STOP_CHUNK
    while True:
        if t >= t_end:
            stop = STOP_END_TIME
            break
        if accepted == ts.shape[0] or taken == tries:
            break
        t_needed = max(t_needed, t + min(h, h_max))
        h = min(h, t_end - t, h_max)
        status = rigid_kernel.fsal_step(a, e, Y, F, h, K, inv_inertia, clip_normal, push_normals,
                                        point, 1, corners, data, base, vertices, leaves, radius,
                                        clearance, Y_new, F_new, err, volumes)
        if status != rigid_kernel.STATUS_OK:
            stop = STOP_STEP
            break
        taken += 1
        acc = 0.0
        for c in range(n):
            z = err[0, c] / tol[c]
            acc += z * z
        en = math.sqrt(acc / NORM_COUNT)
        if not math.isfinite(en):
            h *= NONFINITE_FACTOR
            rejected = True
            continue
        if en > 1.0:
            h *= max(MIN_FACTOR, SAFETY * en ** exponent)
            rejected = True
            continue
        for b in range(count):
            q = math.sqrt(Y_new[b, 6] ** 2 + Y_new[b, 7] ** 2 + Y_new[b, 8] ** 2 + Y_new[b, 9] ** 2)
            for c in range(6, 10):
                Y_new[b, c] /= q
        g = _lowest_height(Y_new[0], point, clip_normal, vertices, all_vertices, clearance, tree)
        if penetrated and g >= 0.0:
            stop = STOP_END                     # Python takes this step again and ends there
            break
        if g < 0.0:
            centre = ((Y_new[0, 0] - point[0]) * clip_normal[0] + (Y_new[0, 1] - point[1]) * clip_normal[1]
                      + (Y_new[0, 2] - point[2]) * clip_normal[2])
            if centre <= 0.0:
                stop = STOP_SUNK
                break
            penetrated = True
        if first_step == 0.0:
            first_step = h
        peak = max(peak, volumes[0])
        t = t + h
        ts[accepted] = t
        for c in range(n):
            ys[accepted, c] = Y_new[0, c]
            fs[accepted, c] = F_new[0, c]
        Y[:, :] = Y_new
        F[:, :] = F_new
        accepted += 1
        h *= min(1.0 if rejected and hold else MAX_FACTOR, SAFETY * max(en, ERROR_FLOOR) ** exponent)
        rejected = False
    clock[T], clock[H], clock[T_NEEDED], clock[FIRST_STEP], clock[PEAK_VOLUME] = t, h, t_needed, first_step, peak
    clock[PENETRATED] = 1.0 if penetrated else 0.0
    clock[REJECTED] = 1.0 if rejected else 0.0
    clock[TAKEN], clock[ACCEPTED] = taken, accepted
    return stop


if jit.ENABLED:
    quintic_basis = jit.compile_kernel(quintic_basis, inline=True)
    cubic_basis = jit.compile_kernel(cubic_basis, inline=True)
    _lowest_height = jit.compile_kernel(_lowest_height)
    lowest_kernel = _lowest_height
    end_height_kernel = jit.compile_kernel(_end_height)
    advance_kernel = jit.compile_kernel(_advance)
else:
    advance_kernel = lowest_kernel = end_height_kernel = None


def readonly(array: np.ndarray) -> np.ndarray:
    """A read-only view of a C-ordered float64 array (numba compiles one signature per
    writability: the prepared meshes' vertices are read-only, so every caller passes that)."""
    view = np.ascontiguousarray(array, dtype=np.float64).view()
    view.flags.writeable = False
    return view


#: ``FaceTree.walk_arrays`` of no tree (a ``LocalClip``'s mesh: its band and vertices answer).
NO_TREE = (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0), np.zeros((0, 3)),
           np.zeros((0, 3)), np.zeros(0), np.zeros(0), np.zeros((0, 3, 3)))
#: The mesh's vertices for a ``FaceTree`` mesh: none (its walk answers; read-only like a
#: prepared mesh's, so both meshes share one compiled signature).
NO_MESH_VERTICES = readonly(np.zeros((0, 3)))


class ContactSteps:
    """``_advance`` for one contact: a ``rigid_kernel.CompiledPlaneLaw`` on a ``LocalClip``
    or a ``TreeClip`` (``of`` returns None for any other law, or without numba), the
    tableau's coefficients and the contact's tolerances (13,)."""

    def __init__(self, compiled, tableau, tol: np.ndarray):
        self.compiled = compiled
        self.a, self.e = rigid_kernel.coefficients(tableau)
        self.exponent = float(tableau.exponent)
        self.stages = tableau.stages
        self.tol = np.array(tol, dtype=np.float64)
        clipper = compiled.clipper
        if type(clipper) is TreeClip:          # built once per mesh, not per contact
            self.all_vertices, self.tree = NO_MESH_VERTICES, clipper.tree.walk_arrays
        else:
            self.all_vertices, self.tree = readonly(clipper.mesh.local_vertices), NO_TREE

    @staticmethod
    def of(compiled, tableau, tol: np.ndarray):
        if (advance_kernel is None or compiled is None or type(compiled.clipper) not in (LocalClip, TreeClip)
                or not tableau.fsal or len(tableau.errors) != 1 or np.shape(tol) != (13,)):
            return None
        warm_up()
        return ContactSteps(compiled, tableau, tol)

    def lowest_height(self, fallback):
        """lowest(x (3,), q (4,)) -> m: member 0's lowest height as ``_advance`` measures it,
        so this loop and the compiled one agree on where a contact ends (``fallback``, the
        Python measure, before the band is built)."""
        law, y = self.compiled, np.zeros(13)

        def lowest(x, q):
            band = law._band()
            if band is None:
                return fallback(x, q)
            y[0:3], y[6:10] = x, q
            return lowest_kernel(y, law.point, law.clip_normal, band[3], self.all_vertices, law.clearance,
                                 self.tree)
        return lowest

    def step_height(self, t0: float, h: float, y0, f0, y1, f1, fallback):
        """height(t) -> m: member 0's lowest height at time t (s) on the dense output of the
        step of h (s) from t0, y0, f0 to y1, f1 (13,) (``_end_height``; ``fallback(t)``
        before the band is built)."""
        law, y = self.compiled, np.zeros(13)
        ends = [np.array(v, dtype=np.float64) for v in (y0, f0, y1, f1)]     # one signature

        def height(t):
            band = law._band()
            if band is None:
                return fallback(t)
            return end_height_kernel((t - t0) / h, h, *ends, law.point, law.clip_normal, band[3],
                                     self.all_vertices, law.clearance, self.tree, y)
        return height

    def run(self, Y: np.ndarray, F: np.ndarray, clock: np.ndarray, t_end: float, h_max: float,
            tries: int):
        """Plain steps from Y, F (B,13) with ``clock`` (``T``..``PENETRATED``, updated in
        place): (stop, Y, F, ts (k,), ys (k,13), fs (k,13)) with new arrays Y, F (the ones
        passed may be held by the caller's record), or None before the band is built."""
        band = self.compiled._band()
        if band is None:
            return None
        Y = np.array(Y, dtype=np.float64, order="C")
        F = np.array(F, dtype=np.float64, order="C")
        count, n = Y.shape
        scratch = [np.empty((count, n)) for _ in range(3)]
        volumes = np.zeros(count)
        ts, ys, fs = np.empty(CAPACITY), np.empty((CAPACITY, n)), np.empty((CAPACITY, n))
        law = self.compiled
        stop = advance_kernel(self.a, self.e, self.exponent, self.tol, float(t_end), float(h_max),
                              int(tries), Y, F, clock, law.constants, law.inv_inertia,
                              law.clip_normal, law.push_normals, law.point, *band,
                              self.all_vertices, law.clipper.mesh.bounding_radius, law.clearance,
                              self.tree, *scratch, volumes, ts, ys, fs)
        if clock[TAKEN]:
            law.law.volume = volumes
        k = int(clock[ACCEPTED])
        return stop, Y, F, ts[:k], ys[:k], fs[:k]


_warm = [False]


def warm_up() -> None:
    """Compile (or load) ``advance_kernel`` once per process on the argument types the
    engine passes (with ``rigid_kernel.warm_up``'s sample arguments)."""
    if _warm[0] or advance_kernel is None or not jit.loads_ahead():
        return
    _warm[0] = True
    (a, e), args, band_args, y, f = rigid_kernel.sample_arguments()
    corners, data, base, vertices, leaves, radius, clearance = band_args
    scratch = [np.empty((1, 13)) for _ in range(3)]
    clock = np.array([0.0, 1e-4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    advance_kernel(a, e, -0.2, np.full(13, 1e-6), 1e-3, 1e-3, 2, y.copy(), f.copy(), clock,
                   *args, corners, data, base, vertices, leaves, readonly(vertices), radius, clearance,
                   NO_TREE, *scratch, np.zeros(1), np.empty(CAPACITY), np.empty((CAPACITY, 13)),
                   np.empty((CAPACITY, 13)))
    point, normal, row, slope = args[4], args[2], np.ascontiguousarray(y[0]), np.ascontiguousarray(f[0])
    lowest_kernel(np.zeros(13), point, normal, vertices, readonly(vertices), clearance, NO_TREE)
    end_height_kernel(0.5, 1e-4, row, slope, row, slope, point, normal, vertices, readonly(vertices),
                      clearance, NO_TREE, np.zeros(13))
