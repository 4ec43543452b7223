"""Volume-keeping correction of a deep squash (near-incompressible ball pressed on a floor).

Volumes and centroids are checked with trimesh (an independent implementation of the
polyhedron integrals). Measured on the 642-node ball, nu = 0.49, before the correction:
-0.09 % (0.1 R), -0.57 % (0.2 R), -1.8 % (0.3 R), -4.4 % (0.4 R), -7.1 % (0.47 R),
-8.5 % (0.5 R); after: below 1e-12 at every depth.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from elastic_anim.bem import ContactDeformer, keep_volume
from elastic_anim.errors import MeshError, ParameterError

R = 0.5
DEPTHS = (0.1, 0.2, 0.3, 0.4, 0.47, 0.5)


@pytest.fixture(scope="module")
def ball():
    m = trimesh.creation.icosphere(subdivisions=3, radius=R)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    return v, f, ContactDeformer(v, f, 1.0e5, 0.49)


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def volume_centroid(v, f):
    m = trimesh.Trimesh(v, f, process=False)
    return m.volume, m.center_mass


@pytest.mark.parametrize("depth", DEPTHS)
def test_volume_kept_at_depth(ball, depth):
    v, f, cd = ball
    rot = rotation([1.0, 2.0, 0.5], 0.7)
    world = v @ rot.T + [0.3, -0.2, 1.0]
    normal = rotation([0.0, 1.0, 0.0], 0.3) @ [0.0, 0.0, 1.0]          # a tilted floor
    low = world[np.argmin(world @ normal)]
    point = low + depth * R * normal
    squashed = world + cd.deform(world, point, normal)
    v0, c0 = volume_centroid(world, f)
    v1, _ = volume_centroid(squashed, f)
    if depth >= 0.4:
        assert v1 / v0 - 1 < -0.04                    # the linear squash loses volume
    du = keep_volume(world, f, squashed, point, normal)
    out = world + du
    v2, c2 = volume_centroid(out, f)
    assert abs(v2 / v0 - 1) < 1e-9                    # floor: 0.5 %
    assert np.abs(c2 - c0).max() < 1e-9 * R           # centre of mass of the rigid phase
    h = (out - point) @ normal
    assert h.min() > -1e-12 * R                       # nothing below the floor
    cn = cd.contact_nodes
    assert np.abs(h[cn]).max() < 1e-12 * R            # the patch stays on it
    assert np.abs(out - squashed).max() < 0.2 * R     # a correction, not a new shape
    # orientation: the volume-mean rotation (1 / 2V) ∫ n × d dS of the correction is zero
    d = out - squashed
    an = np.cross(squashed[f[:, 1]] - squashed[f[:, 0]], squashed[f[:, 2]] - squashed[f[:, 0]]) / 2
    assert np.linalg.norm(np.cross(an, d[f].mean(axis=1)).sum(axis=0)) / (2 * v0) < 1e-9


def test_nothing_to_correct_gives_back_the_input(ball):
    v, f, _ = ball
    floor = v[:, 2].min()
    du = keep_volume(v, f, v, [0.0, 0.0, floor], [0.0, 0.0, 1.0])
    assert np.abs(du).max() < 1e-12 * R


def test_contact_mask_is_kept_fixed(ball):
    v, f, cd = ball
    point = np.array([0.0, 0.0, v[:, 2].min() + 0.3 * R])
    squashed = v + cd.deform(v, point, [0.0, 0.0, 1.0])
    mask = np.zeros(len(v), dtype=bool)
    mask[cd.contact_nodes] = True
    out = v + keep_volume(v, f, squashed, point, [0.0, 0.0, 1.0], contact=mask)
    assert np.allclose(out[mask, 2], point[2], atol=1e-12)
    assert volume_centroid(out, f)[0] == pytest.approx(volume_centroid(v, f)[0], rel=1e-9)


def test_bad_input_is_a_typed_error_and_changes_nothing(ball):
    v, f, _ = ball
    keep = v.copy()
    x = v.copy()
    x[:, 2] *= 0.9
    xc = x.copy()
    floor = [0.0, 0.0, x[:, 2].min()]
    bad_x = x.copy()
    bad_x[3, 1] = np.nan
    for args, field in [((v, f, x[:5], floor, [0, 0, 1]), "displaced_vertices"),
                        ((v, f, bad_x, floor, [0, 0, 1]), "displaced_vertices"),
                        ((v, f, x, floor, [0, 0, 0]), "plane_normal"),
                        ((v, f, x, [0, 0], [0, 0, 1]), "plane_point"),
                        ((v, f, x, [0, 0, 10.0], [0, 0, 1]), "displaced_vertices")]:
        with pytest.raises(ParameterError) as err:
            keep_volume(*args)
        assert err.value.field == field
    with pytest.raises(ParameterError) as err:
        keep_volume(v, f, x, floor, [0, 0, 1], contact=np.ones(3, dtype=bool))
    assert err.value.field == "contact"
    with pytest.raises(MeshError):
        keep_volume(v, f[1:], x, floor, [0, 0, 1])
    assert np.array_equal(v, keep) and np.array_equal(x, xc)
