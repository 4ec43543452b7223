"""A wobbling body's flight rotation (``free_rotation.FreeRotation``): against
``scipy.integrate.solve_ivp`` on Euler's equations, its invariants (the kinetic energy of
the spin stays constant), and the compiled step against the Python step it stands in for."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from elastic_anim import rotation as rot
from elastic_anim.dynamics import free_rotation

INERTIA = np.array([[1.0, 0.2, 0.0], [0.2, 2.0, -0.1], [0.0, -0.1, 3.5]])
Q0 = np.array([0.9, 0.1, -0.3, 0.2]) / np.linalg.norm([0.9, 0.1, -0.3, 0.2])
OMEGA0 = np.array([2.0, -5.0, 3.0])
TIMES = np.linspace(0.0, 3.0, 61)


def reference(times):
    """q(t) (k,4) by solve_ivp (rtol 1e-12) of dq/dt = 0.5 [0, omega] q with the body-frame
    angular momentum obeying Euler's equations, I dw/dt = (I w) x w (body frame)."""
    inv = np.linalg.inv(INERTIA)
    w0 = rot.to_matrix(Q0).T @ OMEGA0                      # body-frame angular velocity

    def rhs(_, y):
        q, w = y[:4], y[4:]
        world = rot.to_matrix(q / np.linalg.norm(q)) @ w
        dq = 0.5 * rot.multiply(np.array([0.0, *world]), q)
        return np.concatenate([dq, inv @ np.cross(INERTIA @ w, w)])

    sol = solve_ivp(rhs, (0.0, times[-1]), np.concatenate([Q0, w0]), method="DOP853",
                    t_eval=times, rtol=1e-12, atol=1e-14)
    q = sol.y[:4].T
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def aligned(q, ref):
    """q with each row's sign chosen as ref's (q and -q are one rotation)."""
    return np.where((np.sum(q * ref, axis=1) < 0.0)[:, None], -q, q)


def test_the_rotation_follows_eulers_equations_and_keeps_its_energy():
    motion = free_rotation.FreeRotation(INERTIA, 0.0, Q0, OMEGA0)
    q = np.array([motion.at(t) for t in TIMES])
    ref = reference(TIMES)
    assert np.abs(aligned(q, ref) - ref).max() < 1e-8
    energy = [0.5 * motion.omega(qq) @ motion.momentum for qq in q]
    assert np.ptp(energy) < 1e-9 * energy[0]


@pytest.mark.skipif(free_rotation.rotation_step is None, reason="numba is not installed or turned off")
def test_the_compiled_step_takes_the_python_steps(monkeypatch):
    fast = free_rotation.FreeRotation(INERTIA, 0.0, Q0, OMEGA0)
    q_fast = np.array([fast.at(t) for t in TIMES])
    monkeypatch.setattr(free_rotation, "rotation_step", None)
    slow = free_rotation.FreeRotation(INERTIA, 0.0, Q0, OMEGA0)
    q_slow = np.array([slow.at(t) for t in TIMES])
    # the same steps; their sizes agree to the rounding of error estimates near 1e-12
    # (differences of nearly equal stage sums), the orientations to rounding
    assert len(fast.ts) == len(slow.ts) > 50
    np.testing.assert_allclose(fast.ts, slow.ts, rtol=1e-6)
    assert np.abs(q_fast - q_slow).max() < 1e-12
