# SPDX-License-Identifier: GPL-3.0-or-later
"""The bake cache: the trajectory of the last bake of every object, keyed by its inputs.

A rebake (or a refit) from bit-identical inputs reuses the trajectory instead of integrating
again: the engine is deterministic, so it is what a rerun gives. Held in memory only (not
saved with the file); objects are keyed by name.
"""

from __future__ import annotations

import hashlib

import numpy as np

from ..gather import collider

#: {object name: (inputs fingerprint, trajectory)} of the last bake.
_LAST_BAKE: dict = {}


def fingerprint(inputs) -> str:
    """Digest of everything the engine reads from ``BakeInputs`` (exact bytes)."""
    h = hashlib.sha1()
    for arr in (inputs.body.vertices, inputs.body.faces, inputs.plane_point, inputs.plane_normal,
                inputs.gravity, inputs.velocity, inputs.angular_velocity, inputs.times):
        h.update(np.ascontiguousarray(arr).tobytes())
    params = [inputs.contact] + list(inputs.segments)
    h.update(repr([(p.kappa, p.damping, tuple(p.tilt), p.friction) for p in params]).encode())
    h.update(collider.fingerprint(inputs.colliders))
    h.update(repr((inputs.body.mass, inputs.air_drag, len(inputs.segments), inputs.contact_model,
                   inputs.rtol)).encode())
    return h.hexdigest()


def remember(name: str, inputs, trajectory) -> None:
    """Keep ``trajectory`` as the bake of object ``name`` from ``inputs``."""
    _LAST_BAKE[name] = (fingerprint(inputs), trajectory)


def last_trajectory(obj, inputs):
    """The trajectory of the last bake of ``obj`` (an object or its name) if it was baked
    from exactly ``inputs``, else None."""
    hit = _LAST_BAKE.get(getattr(obj, "name", obj))
    return hit[1] if hit is not None and hit[0] == fingerprint(inputs) else None
