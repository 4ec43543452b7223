"""Property tests: random closed meshes, poses, parameters and targets.

The engine either succeeds with finite numbers or raises its own typed error; nothing else.
Each property counts the examples that ran through (no typed error) and the test asserts a
floor on them, so a property cannot pass by raising on every example. The examples are
derandomized: the same every run.
"""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from elastic_anim import rotation as rot
from elastic_anim.dynamics import BounceModel, ClippingMesh, ContactParams, PlaneCollider, initial_state, run
from elastic_anim.errors import ElasticAnimError
from elastic_anim.mesh import ElasticBody, icosphere
from elastic_anim.refit import RefitOptions, refit, targets_from_moves

SETTINGS = settings(max_examples=20, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])
_SPHERE = icosphere(1.0, 1)
# Share of the examples that must run through (the rest may raise a typed error). Today's
# derandomized examples: clip 20 of 20, simulate 18 of 20, refit 6 of 6; the floors leave
# room for another hypothesis version drawing other examples.
CLIP_FLOOR = 0.8
SIMULATE_FLOOR = 0.6
REFIT_FLOOR = 0.5


@st.composite
def meshes(draw):
    """A convex hull of random points, or a star-shaped (non-convex) bumpy sphere."""
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    scale = draw(st.floats(0.05, 3.0))
    if draw(st.booleans()):
        pts = rng.normal(size=(draw(st.integers(6, 40)), 3))
        hull = ConvexHull(pts)
        f = hull.simplices.copy()
        # Qhull does not orient simplices: make every normal point away from the centre.
        a, b, c = pts[f[:, 0]], pts[f[:, 1]], pts[f[:, 2]]
        inward = np.einsum("ij,ij->i", np.cross(b - a, c - a), a - pts.mean(axis=0)) < 0
        f[inward] = f[inward][:, ::-1]
        return pts * scale, f
    v, f = _SPHERE
    radii = rng.uniform(0.4, 1.6, size=len(v))
    return v * radii[:, None] * scale, f


def finite(*arrays):
    return all(np.isfinite(np.asarray(a, float)).all() for a in arrays)


class Tally:
    """Examples a property saw (``tried``) and ran through without a typed error (``ran``)."""

    def __init__(self):
        self.tried = 0
        self.ran = 0

    def check(self, floor: float):
        assert self.tried > 0
        assert self.ran >= floor * self.tried, f"only {self.ran} of {self.tried} examples ran through"


CLIP, SIMULATE, REFIT = Tally(), Tally(), Tally()


@SETTINGS
@given(meshes(), st.floats(-2.0, 2.0), st.lists(st.floats(-1, 1), min_size=4, max_size=4))
def clip_volume_is_bounded_and_finite(mesh, height, qv):
    CLIP.tried += 1
    try:
        body = ElasticBody(*mesh, mass=1.0)
    except ElasticAnimError:
        return
    q = np.array(qv) + [1e-3, 0, 0, 0]
    r = rot.to_matrix(rot.normalize(q))
    p = ClippingMesh(body.local_vertices, body.faces).clip(
        r, np.array([0, 0, height * body.bounding_radius]), PlaneCollider())
    assert 0.0 <= p.volume <= body.volume * (1 + 1e-9)
    assert finite(p.centroid)
    CLIP.ran += 1


def test_clip_volume_is_bounded_and_finite():
    clip_volume_is_bounded_and_finite()
    CLIP.check(CLIP_FLOOR)


@SETTINGS
@given(meshes(), st.floats(3.0, 9.0), st.floats(-3.0, 0.0), st.floats(0.0, 10.0),
       st.floats(0.3, 3.0), st.lists(st.floats(-3, 3), min_size=3, max_size=3),
       st.lists(st.floats(-5, 5), min_size=3, max_size=3))
def simulate_succeeds_finite_or_raises_typed(mesh, log_kappa, log_mass, damping, drop, vel, spin):
    SIMULATE.tried += 1
    try:
        body = ElasticBody(*mesh, mass=10.0 ** log_mass)
        model = BounceModel(body, [PlaneCollider()], (0, 0, -9.81), time_limit=10.0)
        start = initial_state(body.center_of_mass + [0, 0, drop * body.bounding_radius + body.bounding_radius],
                              vel, [1, 0, 0, 0], spin)
        traj = run(model, start, ContactParams(10.0 ** log_kappa, damping), [], 0.6)
    except ElasticAnimError:
        return
    pos, ori, contact = traj.sample(np.linspace(0, 0.6, 15))
    assert finite(pos, ori)
    assert np.allclose(np.linalg.norm(ori, axis=1), 1.0)
    for c in traj.contacts:
        assert finite(c.start_position, c.end_position, c.peak_volume)
    SIMULATE.ran += 1


def test_simulate_succeeds_finite_or_raises_typed():
    simulate_succeeds_finite_or_raises_typed()
    SIMULATE.check(SIMULATE_FLOOR)


@settings(max_examples=6, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3), st.booleans(), st.sampled_from(["sequential", "auto"]))
def refit_finite_or_typed(shift, launch, mode):
    REFIT.tried += 1
    v, f = icosphere(0.5, 1)
    model = BounceModel(ElasticBody(v, f, mass=1.0), [PlaneCollider()], (0, 0, -9.81), time_limit=10.0)
    start = initial_state([0, 0, 1.0], [1.0, 0, 0], [1, 0, 0, 0], [0, 0, 0])
    base = ContactParams(2.5e5, 0.3)
    original = run(model, start, base, [], 1.2)
    last = original.contacts[-1]
    try:
        targets = targets_from_moves(original, {("start", last.index): last.start_position + shift},
                                     fit_launch_velocity=launch)
        res = refit(model, start, base, [], 1.2, original, targets,
                    RefitOptions(mode=mode, fit_launch_velocity=launch, max_iterations=5))
    except ElasticAnimError:
        return
    assert all(np.isfinite([p.kappa, p.damping]).all() and p.kappa > 0 and p.damping >= 0
               for p in res.segments)
    assert finite(res.launch_velocity)
    assert all(r["error"] is None or np.isfinite(r["error"]) for r in res.residuals)
    REFIT.ran += 1


def test_refit_finite_or_typed():
    refit_finite_or_typed()
    REFIT.check(REFIT_FLOOR)
