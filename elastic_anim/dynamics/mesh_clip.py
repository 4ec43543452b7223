"""``MeshClip``: the exact volume of a rigid body inside a mesh collider, for one contact.

The volume of body B inside the solid C of a sheet (``mesh_sheets``), projected along the
sheet's axis d (u in the plane, h along d; sign s = +-1 of a face seen along +-d):

    V = - sum_{f in C, g in B} s_f s_g  int_{P_f & P_g, h_f > h_g} (h_f(u) - h_g(u)) du

(divergence theorem with the field d * [length of B behind the point along -d]; every
cancelling term far behind the body drops out), the first moment

    M = - sum s_f s_g int [(h_f - h_g) u + (h_f^2 - h_g^2)/2 d] du

and the area vector of the collider surface inside the body
``N = sum_f n_f / |n_f . d| * (- sum_g s_g area(P_f & P_g, h_f > h_g))``, the direction the
collider pushes. Each (f, g) pair is a convex polygon (the body triangle clipped by the
three edges of the collider triangle and the line h_f = h_g): the integrals are exact
(``mesh_geometry.overlap_integrals``), so V, the centroid and N are exact for polyhedra, up
to rounding. Only body faces below some collider face of the column over the body (and
collider faces in that column) are paired.

Units: m, m^2, m^3. Poses: rotation (B,3,3), position (B,3) of the centre of mass.
"""

from __future__ import annotations

import numpy as np

from .mesh_geometry import inside_count, overlap_integrals, point_triangle_distance, segment_distance

#: Volumes below this fraction of the body's bounding cube are rounding (a cancelled column).
VOLUME_ROUNDING = 1e-13
#: After a rebuild for a spread batch, the margin covers this multiple of the spread.
SPREAD_FACTOR = 4.0
#: ``height_rate`` differences the separation over this fraction of the body radius of motion.
RATE_STEP = 1e-6
#: Cost of a column face in ``MeshClip._columns`` beside its pairs (its bookkeeping).
FACE_COST = 0.01
#: Body vertices are measured against the collider in chunks of this many (memory).
VERTEX_CHUNK = 512


def face_lines(uv: np.ndarray, h: np.ndarray, sign: np.ndarray):
    """(alpha (F,3,2), beta (F,3), gamma (F,2), delta (F,), sign (F,)) of projected triangles
    (uv (F,3,2) counter-clockwise corners m, h (F,3) their heights m; see ``mesh_geometry``).
    Edge-on triangles (sign 0) get a flat plane and lines that contain nothing."""
    edge = np.roll(uv, -1, axis=1) - uv
    alpha = np.stack([-edge[:, :, 1], edge[:, :, 0]], axis=2)
    beta = -np.einsum("fec,fec->fe", alpha, uv)
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    dh1, dh2 = h[:, 1] - h[:, 0], h[:, 2] - h[:, 0]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    live = sign != 0
    det = np.where(live, det, 1.0)
    gamma = np.stack(
        [(dh1 * e2[:, 1] - dh2 * e1[:, 1]) / det, (e1[:, 0] * dh2 - e2[:, 0] * dh1) / det], axis=1
    )
    gamma[~live] = 0.0
    delta = h[:, 0] - np.einsum("fc,fc->f", gamma, uv[:, 0])
    beta[~live] = -1.0
    return alpha, beta, gamma, delta, sign.astype(np.float64)


class LocalSheet:
    """One sheet's faces in the column over a contact, relative to the reference point."""

    def __init__(self, frame, faces: np.ndarray, origin: np.ndarray):
        self.d, self.e1, self.e2 = frame.d, frame.e1, frame.e2
        uv = frame.uv[faces] - np.array([origin @ frame.e1, origin @ frame.e2])
        h = frame.h[faces] - origin @ frame.d
        self.alpha, self.beta, self.gamma, self.delta, self.sign = face_lines(
            uv, h, frame.sign[faces]
        )
        self.weight = frame.normal_weight[faces]  # (F,3) n / |n.d|
        self.inv_cos = np.linalg.norm(self.weight, axis=1)
        self.lo, self.hi, self.top = uv.min(axis=1), uv.max(axis=1), h.max(axis=1)
        self.count = len(faces)

    def integrate(self, world: np.ndarray, faces: np.ndarray):
        """Volume (B,), moment (B,3), area vector (B,3), area (B,) of the body (vertices
        ``world`` (B,n,3) relative to the origin, triangles ``faces`` (m,3)) in this sheet."""
        n_pose = len(world)
        out = np.zeros((n_pose, 8))
        if self.count == 0:
            return out
        proj = world @ np.stack([self.e1, self.e2, self.d], axis=1)  # (B,n,3)
        # A body face can only be below a collider face if one of its corners is.
        low_corner = proj[:, :, 2] < self.top.max()
        pose, body_face = np.nonzero(low_corner[:, faces].any(axis=2))
        tri = proj[pose[:, None], faces[body_face]]  # (C,3,3)
        lo, hi = tri[:, :, :2].min(axis=1), tri[:, :, :2].max(axis=1)
        twice = (tri[:, 1, 0] - tri[:, 0, 0]) * (tri[:, 2, 1] - tri[:, 0, 1]) - (
            tri[:, 1, 1] - tri[:, 0, 1]
        ) * (tri[:, 2, 0] - tri[:, 0, 0])
        top, bottom = self.hi.max(axis=0), self.lo.min(axis=0)
        cand = (
            (twice != 0.0)
            & (lo[:, 0] <= top[0])
            & (lo[:, 1] <= top[1])
            & (hi[:, 0] >= bottom[0])
            & (hi[:, 1] >= bottom[1])
        )
        pose, tri, twice, lo, hi = pose[cand], tri[cand], twice[cand], lo[cand], hi[cand]
        if len(pose) == 0:
            return out
        low = tri[:, :, 2].min(axis=1)
        # (collider face, body face) pairs whose boxes overlap, the body face below the top.
        hit = (
            (self.lo[:, 0, None] <= hi[None, :, 0])
            & (self.lo[:, 1, None] <= hi[None, :, 1])
            & (self.hi[:, 0, None] >= lo[None, :, 0])
            & (self.hi[:, 1, None] >= lo[None, :, 1])
            & (self.top[:, None] > low[None])
        )
        f, c = np.nonzero(hit)
        body_tri = tri[c]
        # phi = h_f - h_g is linear on the body triangle: no positive part unless at a corner.
        phi_corner = (
            np.einsum("pkc,pc->pk", body_tri[:, :, :2], self.gamma[f])
            + self.delta[f, None]
            - body_tri[:, :, 2]
        )
        keep = phi_corner.max(axis=1) > 0.0
        f, c, body_tri = f[keep], c[keep], body_tri[keep]
        if len(f) == 0:
            return out
        s_g = np.sign(twice[c])
        flip = s_g < 0
        body_tri[flip] = body_tri[flip][:, [0, 2, 1]]
        area, phi, phi_u, psi = overlap_integrals(
            body_tri, self.alpha[f], self.beta[f], self.gamma[f], self.delta[f]
        )
        w = -self.sign[f] * s_g
        inside_area = -s_g * area  # projected area of f in B
        vals = np.concatenate(
            [
                (w * phi)[:, None],
                w[:, None]
                * (phi_u[:, :1] * self.e1 + phi_u[:, 1:] * self.e2 + psi[:, None] * self.d),
                inside_area[:, None] * self.weight[f],
                (inside_area * self.inv_cos[f])[:, None],
            ],
            axis=1,
        )
        at = pose[c]
        for k in range(8):
            out[:, k] = np.bincount(at, weights=vals[:, k], minlength=n_pose)
        return out


class MeshClip:
    """Volume, centroid and normal of a body inside a ``MeshCollider`` near one contact.

    Args:
        collider: the ``MeshCollider``.
        body: a ``ClippingMesh`` (``local_vertices`` (n,3) m about the centre of mass,
            ``faces`` (m,3), ``bounding_radius`` m).
        position: (3,) m, the centre of mass the face set is built around.
        margin: m; the set holds every face that can matter while the centre of mass stays
            within ``margin`` of where it was built, and is rebuilt when it leaves.
    """

    def __init__(self, collider, body, position: np.ndarray, margin: float):
        self.collider = collider
        self.vertices = np.ascontiguousarray(body.local_vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(body.faces, dtype=np.int64)
        self.radius = float(body.bounding_radius)
        corners = self.vertices[self.faces]
        #: Every point of a body face is within this distance (m) of one of its vertices.
        self.face_reach = float(np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2).max())
        self.scale = self.radius**3 * VOLUME_ROUNDING
        self.margin = float(margin)
        self.rebuilds = 0
        self._build(np.asarray(position, dtype=np.float64))

    def _build(self, origin: np.ndarray):
        """Collect the column faces of every sheet and the near faces around ``origin`` (3,)."""
        reach = self.radius + self.margin
        self.origin = origin.copy()
        self.sheets = []
        for sheet in self.collider.sheets:
            views = self.collider.views if sheet.closed and self.collider.views else [sheet]
            options = [option for view in views for option in self._columns(view, origin, reach)]
            _, frame, chosen = min(options, key=lambda option: option[0])
            self.sheets.append(LocalSheet(frame, chosen, origin))
        near = self.collider.near_faces(origin, reach)
        self.near = self.collider.corners[near] - origin  # (F,3,3)
        self.rebuilds += 1

    def _columns(self, sheet, origin: np.ndarray, reach: float) -> list:
        """(cost, frame, faces) of each way ``sheet`` can be seen over the body at ``origin``
        (its axis, and for a closed sheet also the opposite one). The cost estimates the
        face pairs of a clip: each column face counts the fraction of the body below its
        top times its projected area over the body's disc (at most 1), plus a little."""
        up = sheet.frames[0]
        faces = sheet.query(np.array([origin @ up.e1, origin @ up.e2]), reach)
        h = float(origin @ up.d)
        disc = np.pi * self.radius**2
        out = []
        for k, frame in enumerate(sheet.frames):
            if k == 0:
                chosen = faces[sheet.h_range[faces, 1] > h - reach]
                top, level = sheet.h_range[chosen, 1], h
            else:
                chosen = faces[sheet.h_range[faces, 0] < h + reach]
                top, level = -sheet.h_range[chosen, 0], -h
            below = np.clip((top - (level - self.radius)) / (2.0 * self.radius), 0.0, 1.0)
            shadow = np.minimum(sheet.area[chosen] * np.abs(sheet.unit_normal[chosen] @ frame.d) / disc, 1.0)
            cost = float((below * shadow).sum()) + FACE_COST * len(chosen)
            out.append((cost, frame, chosen))
        return out

    def _follow(self, position: np.ndarray):
        """Rebuild the face set if any centre of mass (B,3) has left it."""
        shift = np.linalg.norm(position - self.origin, axis=1)
        if float(shift.max()) >= self.margin:
            spread = float(np.linalg.norm(position - position[0], axis=1).max())
            self.margin = max(self.margin, SPREAD_FACTOR * spread)
            self._build(position[0])

    def integrals(self, rotation: np.ndarray, position: np.ndarray) -> np.ndarray:
        """(B,8): volume m^3, moment (3) m^4 about the origin, area vector (3) m^2 and area
        m^2 of the collider surface inside the body, for poses (B,3,3), (B,3)."""
        rotation = np.asarray(rotation, dtype=np.float64).reshape(-1, 3, 3)
        position = np.asarray(position, dtype=np.float64).reshape(-1, 3)
        self._follow(position)
        world = (
            np.einsum("bij,nj->bni", rotation, self.vertices) + (position - self.origin)[:, None]
        )
        total = sum(sheet.integrate(world, self.faces) for sheet in self.sheets)
        total[total[:, 0] <= self.scale] = 0.0
        return total

    def clip_batch(self, rotation: np.ndarray, position: np.ndarray):
        """Volume (B,) m^3, centroid (B,3) m and unit normal (B,3) for poses (B,3,3), (B,3).

        The normal is the area-weighted outward normal of the collider surface inside the
        body (the direction the collider pushes). Where nothing is inside, the normal is
        the nearest collider face's normal and the centroid the body's lowest vertex along
        it (the centroid's limit as V -> 0 for a contact starting at a vertex, as the plane
        clip gives: the damping of a member that has just left acts there).
        """
        position = np.asarray(position, dtype=np.float64).reshape(-1, 3)
        rotation = np.asarray(rotation, dtype=np.float64).reshape(-1, 3, 3)
        total = self.integrals(rotation, position)
        volume = total[:, 0]
        inside = volume > 0.0
        centroid = np.empty((len(volume), 3))
        normal = np.empty((len(volume), 3))
        safe = np.where(inside, volume, 1.0)
        centroid[:] = self.origin + total[:, 1:4] / safe[:, None]
        length = np.linalg.norm(total[:, 4:7], axis=1)
        normal[:] = total[:, 4:7] / np.where(length > 0.0, length, 1.0)[:, None]
        for b in np.flatnonzero(~inside | (length == 0.0)):
            normal[b] = self._nearest_normal(position[b])
            if not inside[b]:
                turned = self.vertices @ (rotation[b].T @ normal[b])
                centroid[b] = position[b] + rotation[b] @ self.vertices[int(np.argmin(turned))]
        return np.where(inside, volume, 0.0), centroid, normal

    def clip(self, rotation: np.ndarray, position: np.ndarray):
        """``clip_batch`` for one pose: rotation (3,3), position (3,) -> volume m^3, centroid
        (3,) m, normal (3,)."""
        v, c, n = self.clip_batch(np.asarray(rotation)[None], np.asarray(position)[None])
        return float(v[0]), c[0], n[0]

    def _nearest_normal(self, x: np.ndarray) -> np.ndarray:
        """Unit normal (3,) of the near face closest to point x (3,) m (+z when none is near)."""
        if len(self.near) == 0:
            return np.array([0.0, 0.0, 1.0])
        c = self.near
        dist = point_triangle_distance((x - self.origin)[None], c[:, 0], c[:, 1], c[:, 2])[0]
        tri = c[int(np.argmin(dist))]
        n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
        return n / np.linalg.norm(n)

    def _centre_gap(self, x: np.ndarray) -> float:
        """Exact distance (m) from the centre x (3,) to the collider: over the near faces, or
        over the whole collider when none of them is within the near set's reach."""
        cap = self.radius + self.margin - float(np.linalg.norm(x - self.origin))
        c = self.near
        dist = (
            float(point_triangle_distance((x - self.origin)[None], c[:, 0], c[:, 1], c[:, 2]).min())
            if len(c)
            else np.inf
        )
        return dist if dist < cap else self.collider.distance(x)

    def _inside(self, x: np.ndarray) -> bool:
        """Whether point x (3,) m is inside the collider (counted over the column faces)."""
        rel = x - self.origin
        count = 0.0
        for s in self.sheets:
            if s.count:
                u = np.array([[rel @ s.e1, rel @ s.e2]])
                count += float(
                    inside_count(
                        u, np.array([rel @ s.d]), s.alpha, s.beta, s.gamma, s.delta, s.sign
                    )[0]
                )
        return count > 0.5

    def lowest_height(self, rotation: np.ndarray, position: np.ndarray) -> float:
        """Signed separation (m): > 0 clear (a lower bound on the gap), < 0 penetrating.

        1. The bounding sphere's gap to the collider (exact point-triangle distances), if
           positive, and the body is outside (a lower bound on the true gap).
        2. Otherwise the exact volume: V > 0 (any penetration, by vertices, edges or faces of
           either mesh: a thin wall or a sharp edge into a face included) gives minus the
           mean depth V / (area of collider surface inside the body).
        3. Otherwise (inside the sphere's reach, V = 0) the exact distance between the two
           surfaces (``_surface_gap``), so the flight search closes in geometrically; minus
           the depth of the nearest body vertex when it is inside (a crossing shallower than
           V's rounding floor, ``VOLUME_ROUNDING``), so the sign always tells contact.
        """
        x = np.asarray(position, dtype=np.float64).reshape(3)
        if float(np.linalg.norm(x - self.origin)) >= self.margin:
            self._build(x)
        gap = self._centre_gap(x)
        if gap > self.radius:
            return -gap - self.radius if self._inside(x) else gap - self.radius
        total = self.integrals(np.asarray(rotation)[None], x[None])[0]
        if total[0] > 0.0:
            return -total[0] / total[7] if total[7] > 0.0 else -float(np.cbrt(total[0]))
        return self._surface_gap(rotation, x)

    def _surface_gap(self, rotation: np.ndarray, x: np.ndarray) -> float:
        """Exact distance (m) between the body's surface at the pose and the near collider
        faces, for surfaces that do not cross: the least of body vertex -> collider face,
        collider vertex -> body face and edge -> edge distances. Each stage only keeps the
        features that can beat the best so far (a body face is within ``face_reach`` of
        its vertices)."""
        c = self.near
        if len(c) == 0:
            return self.radius + self.margin
        rel = self.vertices @ np.asarray(rotation).T + (x - self.origin)
        per_vertex = np.concatenate([
            point_triangle_distance(rel[k : k + VERTEX_CHUNK], c[:, 0], c[:, 1], c[:, 2]).min(axis=1)
            for k in range(0, len(rel), VERTEX_CHUNK)])
        nearest = int(np.argmin(per_vertex))
        best = float(per_vertex[nearest])
        if self._inside(rel[nearest] + self.origin):
            # Crossing by less than the volume's rounding floor: minus that vertex's depth.
            return -best
        # Body faces with a vertex within best + face_reach of the collider.
        close = per_vertex <= best + self.face_reach
        faces = self.faces[close[self.faces].any(axis=1)]
        # Collider triangles that meet the body's bounding sphere grown by best.
        centre = (x - self.origin)[None]
        tris = c[point_triangle_distance(centre, c[:, 0], c[:, 1], c[:, 2])[0] <= self.radius + best]
        if len(tris) == 0 or len(faces) == 0:
            return best
        points = tris.reshape(-1, 3)
        body = rel[faces]
        best = min(best, float(point_triangle_distance(points, body[:, 0], body[:, 1], body[:, 2]).min()))
        pairs = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        edges = np.unique(np.sort(pairs, axis=1), axis=0)
        p0, p1 = rel[edges[:, 0]], rel[edges[:, 1]]
        q0 = tris.reshape(-1, 3)
        q1 = np.roll(tris, -1, axis=1).reshape(-1, 3)
        for k in range(0, len(p0), VERTEX_CHUNK):
            best = min(best, float(segment_distance(p0[k : k + VERTEX_CHUNK], p1[k : k + VERTEX_CHUNK], q0, q1).min()))
        return best

    def height_rate(
        self, rotation: np.ndarray, position: np.ndarray, velocity: np.ndarray, omega: np.ndarray
    ) -> float:
        """d/dt (m/s) of ``lowest_height`` in contact (minus the mean depth V / area) for the
        body moving rigidly with velocity (3,) m/s and angular velocity omega (3,) rad/s
        (world), by a central difference over RATE_STEP of the radius of motion, or a
        backward one where the later pose is clear (the end of a contact; one batch of three
        clips). Zero when the body is not penetrating or not moving."""
        v = np.asarray(velocity, dtype=np.float64)
        w = np.asarray(omega, dtype=np.float64)
        speed = float(np.linalg.norm(v)) + float(np.linalg.norm(w)) * self.radius
        if speed == 0.0:
            return 0.0
        dt = RATE_STEP * self.radius / speed
        x = np.asarray(position, dtype=np.float64).reshape(3)
        steps = (-2.0, -1.0, 1.0)
        poses = [_rotation_matrix(k * dt * w) @ np.asarray(rotation, dtype=np.float64) for k in steps]
        total = self.integrals(np.array(poses), np.array([x + k * dt * v for k in steps]))
        live = (total[:, 0] > 0.0) & (total[:, 7] > 0.0)
        depth = total[:, 0] / np.where(live, total[:, 7], 1.0)
        if live[1] and live[2]:
            return float(-(depth[2] - depth[1]) / (2.0 * dt))
        if live[0] and live[1]:
            return float(-(depth[1] - depth[0]) / dt)
        return 0.0


def _rotation_matrix(vector: np.ndarray) -> np.ndarray:
    """Rotation matrix (3,3) of a rotation vector (3,) rad (Rodrigues)."""
    angle = float(np.linalg.norm(vector))
    if angle == 0.0:
        return np.eye(3)
    k = vector / angle
    cross = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * cross + (1.0 - np.cos(angle)) * cross @ cross
