"""The lockstep members' derivatives of a RIGID contact against central differences."""

import numpy as np

from elastic_anim.dynamics import ContactParams


def rigid_params(z) -> ContactParams:
    """(kappa, R, mu) around (2e5, 1, 0.4) from z (3,): log kappa, R and mu offsets."""
    return ContactParams(2e5 * np.exp(z[0]), 1.0 + z[1], friction=0.4 + z[2])


def lockstep_and_central(model, s, eps: float = 1e-6, h: float = 1e-2):
    """(lockstep (10, 3), central (10, 3)): d(end t, x, v, omega) / d(log kappa, R, mu) of
    contact 0 from state ``s``, by one ``contact_batch`` of perturbed members and by central
    differences of whole contacts."""
    z = np.zeros(3)
    members = [rigid_params(z)] + [rigid_params(z + eps * e) for e in np.eye(3)]
    ends, ended = model.contact_batch(np.tile(model.row(s), (4, 1)), s.t, members, 0, 10.0)
    assert ended

    def out(e):
        return np.concatenate([[e.t], e.x, e.v, e.omega])

    lockstep = np.array([(out(ends[i + 1]) - out(ends[0])) / eps for i in range(3)]).T
    central = np.array([(out(model.contact(s, rigid_params(z + h * e), 0, 10.0).end)
                         - out(model.contact(s, rigid_params(z - h * e), 0, 10.0).end)) / (2 * h)
                        for e in np.eye(3)]).T
    return lockstep, central
