"""The refit's Levenberg-Marquardt: its stop rules for targets out of reach change nothing on a
problem that converges, and end a hopeless one early with the same compromise."""

import numpy as np

from elastic_anim.refit.lsq import levenberg_marquardt

LO, HI = np.array([-5.0, -5.0]), np.array([5.0, 5.0])


def rosenbrock(offset: float):
    """Residuals of Rosenbrock's valley plus a constant ``offset`` no z can remove; counts calls."""
    calls = []

    def fun(z):
        calls.append(z.copy())
        return np.array([10.0 * (z[1] - z[0] ** 2), 1.0 - z[0], offset])

    def jac(z):
        return np.array([[-20.0 * z[0], 10.0], [-1.0, 0.0], [0.0, 0.0]])

    return fun, jac, calls


def within(tol):
    return lambda r: float(np.abs(r).max()) < tol


def run(offset, rules, broyden=False, iterations=200):
    fun, jac, calls = rosenbrock(offset)
    kw = {"reachable": within(1e-6)} if rules else {}
    z, r, it, evals, _ = levenberg_marquardt(fun, jac, np.array([-1.2, 1.0]), LO, HI, within(1e-9),
                                             iterations, min_relative_decrease=0.0, broyden=broyden, **kw)
    return z, float(r @ r), it, len(calls)


def test_rules_leave_a_converging_fit_alone():
    for broyden in (False, True):
        plain, ruled = run(0.0, False, broyden), run(0.0, True, broyden)
        np.testing.assert_array_equal(plain[0], ruled[0])
        assert plain[2:] == ruled[2:]
        np.testing.assert_allclose(ruled[0], [1.0, 1.0], atol=1e-6)


def test_out_of_reach_ends_early_at_the_same_compromise():
    plain, ruled = run(0.5, False), run(0.5, True)
    assert ruled[3] < plain[3], (ruled[3], plain[3])
    # the best any z can do is the offset alone: both end within 1 % of its cost
    assert abs(plain[1] - 0.25) < 0.0025 and abs(ruled[1] - 0.25) < 0.0025
    # with Broyden updates the model is rougher: the fit may stop within 10 % of |offset|
    plain, ruled = run(0.5, False, broyden=True), run(0.5, True, broyden=True)
    assert ruled[3] < plain[3], (ruled[3], plain[3])
    assert np.sqrt(ruled[1]) < 1.1 * 0.5



def test_a_fit_settles_on_its_own_jacobian_not_on_its_iteration_limit():
    """``settled``: True when the targets are reached or a Jacobian computed at z finds no
    step that gains (an offset no z removes), False when the iterations run out first."""
    for offset, iterations, settled in ((0.0, 200, True), (3.0, 200, True), (0.0, 3, False)):
        fun, jac, _ = rosenbrock(offset)
        fit = levenberg_marquardt(fun, jac, np.array([-1.2, 1.0]), LO, HI, within(1e-9), iterations,
                                  norm_tolerance=1e-12, reachable=within(1e-6))
        assert fit.settled is settled, (offset, iterations)


def test_a_creeping_step_of_an_updated_jacobian_is_checked_on_a_fresh_one():
    """A Broyden-updated (here: a poor starting) Jacobian whose step only creeps does not end
    the fit: the Jacobian is recomputed at z first, so the fit reaches the least-squares point
    of targets out of reach and settles there, on a Jacobian of its own."""
    a = np.array([[1.0, 0.2], [0.3, 1.0], [1.0, 1.0]])
    b = np.array([1.0, 2.0, 0.5])                       # no z fits all three rows
    fresh = []

    def jac(z):
        fresh.append(z.copy())
        return a

    poor = np.array([[1.0, 0.2], [0.3, 1.0], [1.0, 1.0]]) * 40.0   # steps 40 times too short
    fit = levenberg_marquardt(lambda z: a @ z - b, jac, np.zeros(2), LO, HI, within(1e-9), 50,
                              norm_tolerance=1e-9, broyden=True, jac0=poor)
    best = np.linalg.lstsq(a, b, rcond=None)[0]
    assert fresh, "the fit stopped on the poor Jacobian's creeping step"
    assert fit.settled
    assert np.allclose(fit.z, best, atol=1e-6)
