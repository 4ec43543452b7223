"""The contact-count estimate (``elastic_anim.bounces``, ``limits.check_bounces``): each piece
against a closed form or an independent integration, the count against the engine's own
runs (an upper bound, and not a loose one), and long bouncing runs refused up front on the
real command line (within 15 s, exit 2, one line) while ordinary ones are not."""

import json
import math

import pytest
from scipy.integrate import solve_ivp
from test_limits import ENDS_WITHIN, PEAK_MEMORY, scene

from elastic_anim import bounces, limits
from elastic_anim.dynamics import MAX_PHASES, ContactPhase, simulate
from elastic_anim.errors import ParameterError
from elastic_anim.scene import DEFAULT_RTOL, parse_scene

from cli_runner import run_cli


@pytest.mark.parametrize("zeta", [0.0, 0.01, 0.2, 0.7])
def test_restitution_is_the_damped_spring_s(zeta):
    # m x'' = -k x - c x' from x = 0 at -1 m/s until x = 0 again, integrated by scipy
    t_c = 1e-3
    t_d = math.inf if zeta == 0 else t_c / (2 * zeta)
    rate = 0.0 if zeta == 0 else 1.0 / t_d

    def rhs(t, y):
        return [y[1], -y[0] / t_c ** 2 - rate * y[1]]

    def back(t, y):
        return y[0]
    back.terminal, back.direction = True, 1
    sol = solve_ivp(rhs, (0, 1.0), [0.0, -1.0], events=back, rtol=1e-11, atol=1e-14, first_step=1e-7)
    assert bounces.restitution(t_c, t_d) == pytest.approx(sol.y_events[0][0][1], rel=1e-6)
    # and it lasted at least the pi t_c the estimate charges
    assert sol.t_events[0][0] >= math.pi * t_c * (1 - 1e-9)


def test_overdamped_contact_returns_nothing():
    assert bounces.restitution(1e-3, 0.5e-3) == 0.0
    assert bounces.restitution(1e-3, math.inf) == 1.0


@pytest.mark.parametrize("h, w, g", [(1.0, 0.0, 9.81), (0.3, -2.0, 9.81), (2.0, 3.0, 1.62), (0.0, 1.0, 9.81)])
def test_first_impact_is_the_projectile_s(h, w, g):
    t, u = bounces.first_impact(h, w, g)
    assert h - w * t - 0.5 * g * t * t == pytest.approx(0.0, abs=1e-12)   # it is on the plane
    assert u == pytest.approx(w + g * t)                                  # at that speed
    assert t >= 0.0


def test_no_gravity_toward_the_plane():
    assert bounces.first_impact(1.0, 2.0, 0.0) == (0.5, 2.0)
    assert bounces.first_impact(1.0, -2.0, -9.81)[0] == math.inf
    est = bounces.estimate_bounces(10.0, 1.0, 2.0, 0.0, 1e-3, math.inf, 0.0, 100)
    assert est.contacts == 1


def test_undamped_count_in_closed_form():
    t_c, g, u = 2e-3, 9.81, math.sqrt(2 * 9.81)
    est = bounces.estimate_bounces(100.0, 1.0, 0.0, g, t_c, math.inf, 0.0, 10)
    cycle = math.pi * t_c + 2 * u / g
    assert est.cycle == pytest.approx(cycle)
    assert est.contacts == 1 + math.floor((100.0 - u / g) / cycle)      # counted past the limit
    assert not est.decays and est.rests_from == math.inf


def _engine_contacts(**patch):
    s = parse_scene(scene(**patch))
    traj = simulate(s.body, s.colliders, s.gravity, s.position, s.velocity, s.orientation,
                    s.angular_velocity, s.contact, s.segments, s.air_drag, s.duration, s.rtol,
                    contact_model=s.contact_model)
    return s, sum(isinstance(p, ContactPhase) for p in traj.phases)


def _estimate(s):
    t_c = limits.contact_time(s.body.mass, s.contact.kappa, s.body.bounding_radius)
    c = s.colliders[0]
    height = float((s.position - c.point) @ c.normal) - s.body.bounding_radius
    return bounces.estimate_bounces(s.duration, height, -float(s.velocity @ c.normal),
                                    -float(s.gravity @ c.normal), t_c,
                                    limits.damping_time(s.body.mass, s.contact.damping, s.air_drag),
                                    s.air_drag / s.body.mass, limits.MAX_CONTACTS)


@pytest.mark.parametrize("patch, slack", [
    ({"time.duration": 20}, 1.05),                                    # undamped, 1 m drop
    ({"time.duration": 20, "initial.velocity": [3, 0, 5]}, 1.05),     # thrown up and along
    ({"time.duration": 10, "contact.damping": 5.0}, 2.5),             # decays, then rests
    ({"time.duration": 10, "air_drag": 0.5}, 3.0),                    # air drag only
    ({"time.duration": 4, "initial.position": [0, 0, 0.52]}, 1.6),    # low bounces
])
def test_estimate_bounds_the_engine_s_count(patch, slack):
    s, actual = _engine_contacts(**patch)
    est = _estimate(s)
    assert actual <= est.contacts <= slack * actual + 1, (actual, est)


def test_phase_bound_of_the_engine_is_not_below_the_contact_limit():
    assert 2 * limits.MAX_CONTACTS <= MAX_PHASES


def _check(**patch):
    s = parse_scene(scene(**patch))
    planes = [(c.point, c.normal) for c in s.colliders]
    return limits.check_bounces(s.body.mass, s.body.bounding_radius, [s.contact, *s.segments], s.air_drag,
                                s.duration, (s.gravity, s.position, s.velocity), planes, s.rtol,
                                {"duration": "time.duration"})


def test_ordinary_runs_are_not_refused():
    assert _check() == pytest.approx(3 * limits.STEPS_PER_CONTACT * limits.rtol_factor(DEFAULT_RTOL))  # 3 bounces
    assert _check(**{"time.duration": 1000 / 24}) < limits.MAX_STEPS  # 1000 frames
    assert _check(**{"time.duration": 200, "contact.damping": 5.0}) < limits.MAX_STEPS


def test_long_bouncing_runs_say_the_estimate_and_what_to_change():
    with pytest.raises(ParameterError, match=r"^time.duration: without damping or air drag the body keeps "
                                             r"bouncing on the collider at 4.43 m/s, one bounce every 0.91 s: "
                                             r"2e\+04 s is about 2.2e\+04 contacts \(at most 1e\+04 per run.*"
                                             r"shorten the duration, or add damping or air drag$"):
        _check(**{"time.duration": 20000})
    with pytest.raises(ParameterError, match=r"decay too slowly .*more than 1e\+04 contacts.*raise damping"):
        _check(**{"time.duration": 20000, "contact.damping": 1e-6})
    with pytest.raises(ParameterError, match=r"rests on the collider from 0 s on.*6.75e\+06 integrator steps"):
        _check(**{"time.duration": 20000, "initial.position": [0, 0, 0.5]})
    # a segment that is less damped than the base counts
    with pytest.raises(ParameterError, match="decay too slowly"):
        _check(**{"time.duration": 20000, "contact.damping": 5.0, "segments": [{"kappa": 2.5e5, "damping": 1e-6}]})


def test_rtol_scales_the_steps():
    assert _check(**{"tolerance": 1e-11}) == pytest.approx(10 * _check(**{"tolerance": 1e-6}))


#: Long runs, and the field their refusal names (a damped body is refused first by its
#: resting steps, ``limits.check_dynamics``).
LONG = {
    "undamped_20000s": (scene(**{"time.duration": 20000}), "time.duration"),
    "tiny_damping_20000s": (scene(**{"time.duration": 20000, "contact.damping": 1e-9}), "body.mass"),
    "tiny_air_drag_20000s": (scene(**{"time.duration": 20000, "air_drag": 1e-9}), "body.mass"),
    "resting_undamped_20000s": (scene(**{"time.duration": 20000, "initial.position": [0, 0, 0.5]}),
                                "time.duration"),
    "low_bounces_5000s": (scene(**{"time.duration": 5000, "initial.position": [0, 0, 0.51]}),
                          "time.duration"),
}


@pytest.mark.parametrize("case", sorted(LONG))
def test_long_runs_end_quickly_with_one_line(tmp_path, case):
    path = tmp_path / "scene.json"
    data, field = LONG[case]
    path.write_text(json.dumps(data))
    out = run_cli(["simulate", str(path), "-o", str(tmp_path / "out.json")], timeout=ENDS_WITHIN)
    assert not out.killed and out.seconds < ENDS_WITHIN and out.rc == 2, out.stderr
    lines = out.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"elastic_anim: error: {field}: "), lines
    assert not out.reached                       # refused before integrating
    assert out.peak_bytes < PEAK_MEMORY and not (tmp_path / "out.json").exists()


def test_a_thousand_frames_of_bouncing_run(tmp_path):
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(scene(**{"time.duration": 1000 / 24})))
    out = run_cli(["simulate", str(path), "-o", str(tmp_path / "out.json")], timeout=60)
    assert out.rc == 0, out.stderr
    assert len(json.loads((tmp_path / "out.json").read_text())["contacts"]) == 45

