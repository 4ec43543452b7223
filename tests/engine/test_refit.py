import json
import os
import subprocess
import sys

import numpy as np
import pytest
import trimesh

import elastic_anim.refit.driver as driver
from elastic_anim.dynamics import DRAFT_RTOL, BounceModel, ContactParams, PlaneCollider, initial_state, run
from elastic_anim.errors import CancelledError
from elastic_anim.mesh import ElasticBody, icosphere
from elastic_anim.refit import (
    Marker,
    RefitOptions,
    extract_markers,
    path_length_at,
    redistribute,
    refit,
    targets_from_moves,
)
from elastic_anim.refit.segments import SegmentRunner

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BASE = ContactParams(2.5e5, 0.5)
DURATION = 2.2
#: A marker tolerance (fraction of a bounce) tight enough to pin the constants, not only the
#: markers, to the true ones.
TIGHT_TOLERANCE = 2e-4


@pytest.fixture(scope="module")
def setup():
    v, f = icosphere(0.5, 2)
    model = BounceModel(ElasticBody(v, f, mass=1.0), [PlaneCollider()], (0, 0, -9.81))
    start = initial_state([0, 0, 1.2], [1.0, 0, 0], [1, 0, 0, 0], [0, 0, 0])
    original = run(model, start, BASE, [], DURATION)
    assert len(original.contacts) >= 3
    return model, start, original


def spy(monkeypatch, owner, name, note=lambda *a: 1):
    """Replace ``owner.name`` by a wrapper that calls it and logs ``note(*args)`` per call;
    returns the log."""
    calls = []
    real = getattr(owner, name)

    def wrapper(*a, **k):
        calls.append(note(*a))
        return real(*a, **k)

    monkeypatch.setattr(owner, name, wrapper)
    return calls


def marker_targets(traj, n):
    out = {}
    for c in traj.contacts[:n]:
        out[("start", c.index)] = c.start_position
        if c.end_time is not None:
            out[("end", c.index)] = c.end_position
    return out


def test_redistribution_is_proportional_along_the_path():
    line = [Marker("launch", -1, np.zeros(3), 0.0)] + [
        Marker(k, j, np.array([x, 0.0, 0.0]), x) for x, (k, j) in
        zip([1.0, 2.0, 3.0, 4.0], [("start", 0), ("end", 0), ("start", 1), ("end", 1)])]
    arc = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    pos = redistribute(line, arc, {("end", 1): [6.0, 0.0, 0.0]}, set())
    np.testing.assert_allclose(pos[:, 0], [0.0, 1.5, 3.0, 4.5, 6.0])
    # a pin splits the path: before it scale to zero at the pin, after it scale from it
    pos = redistribute(line, arc, {("end", 1): [6.0, 0.0, 0.0]}, {("end", 0)})
    np.testing.assert_allclose(pos[:, 0], [0.0, 1.0, 2.0, 4.0, 6.0])
    # markers after the last pinned one follow its displacement
    pos = redistribute(line, arc, {("start", 1): [3.0, 1.0, 0.0]}, set())
    np.testing.assert_allclose(pos[4], [4.0, 1.0, 0.0])
    np.testing.assert_allclose(pos[2], [2.0, 2 / 3, 0.0])


def test_path_length_of_a_real_trajectory(setup):
    _, _, traj = setup
    marks = extract_markers(traj)
    arc = path_length_at(traj, [m.time for m in marks])
    assert arc[0] == 0.0 and np.all(np.diff(arc) > 0)
    chords = np.linalg.norm(np.diff([m.position for m in marks], axis=0), axis=1)
    assert np.all(np.diff(arc) >= chords - 1e-9)


@pytest.mark.parametrize("mode", ["sequential", "joint"])
def test_refit_recovers_reachable_targets(setup, mode):
    model, start, original = setup
    n = len(original.contacts)
    truth = [ContactParams(2.5e5 * f, d) for f, d in [(1.6, 0.2), (0.7, 1.0), (1.2, 0.3), (1.0, 0.6)]]
    source = run(model, start, BASE, truth, DURATION)
    targets = marker_targets(source, n)
    # How closely the constants are recovered follows the marker tolerance (a few percent of
    # kappa moves a marker by a fraction of a millimetre): 2e-4 of a bounce pins kappa to 2 %.
    res = refit(model, start, BASE, [], DURATION, original, targets,
                RefitOptions(mode=mode, tolerance=TIGHT_TOLERANCE))
    assert res.mode == mode
    errs = [r["error"] for r in res.residuals]
    assert None not in errs
    assert max(errs) < TIGHT_TOLERANCE * res.bounce_length, res.messages
    assert res.messages == []
    # the result is a solution of (1) with the fitted constants: re-simulating reproduces it
    # (the refit's contact memo, which its own final run used, is gone again)
    assert model.contact_memo is None
    again = run(model, start, BASE, res.segments, DURATION)
    np.testing.assert_allclose(again.marker_positions(), res.trajectory.marker_positions(), atol=1e-12)
    assert res.segments[0].kappa == pytest.approx(truth[0].kappa, rel=0.02)


@pytest.mark.parametrize("mode", ["sequential", "joint"])
def test_single_precision_fits_at_float32_and_its_final_run_reuses_the_fit(setup, mode, monkeypatch):
    """With single precision (Blender's float properties) the fit evaluates the float32
    constants it returns, so the final run finds every contact already integrated, and the
    launch velocity it fits is float32 too."""
    model, start, original = setup
    n = len(original.contacts)
    truth = [ContactParams(2.5e5 * f, d) for f, d in [(1.3, 0.3), (0.8, 0.8), (1.1, 0.4), (1.0, 0.6)]]
    targets = marker_targets(run(model, start, BASE, truth, DURATION), n)
    targets[("start", 0)] = original.contacts[0].start_position + [0.001, 0.0, 0.0]
    integrated = spy(monkeypatch, type(model), "_integrate")
    final = spy(monkeypatch, driver, "run", lambda *a: len(integrated))
    opts = RefitOptions(mode=mode, single_precision=True, fit_launch_velocity=True)
    res = refit(model, start, BASE, [], DURATION, original, targets, opts)
    assert len(final) == 1 and final[0] > 0
    assert len(integrated) == final[0], "the final run integrated contacts the fit had not"
    for p in res.segments:
        assert all(float(np.float32(x)) == x for x in (p.kappa, p.damping, p.friction, *p.tilt))
    assert np.array_equal(res.launch_velocity.astype(np.float32), res.launch_velocity)
    assert res.launch_velocity[0] != start.v[0]


def test_auto_reports_an_out_of_reach_drag_without_the_joint_fit_once_every_bounce_settled(setup, monkeypatch):
    """A drag 2 cm past what the constants give: every bounce's fit ends on a Jacobian of its
    own saying no step reaches or gains, so AUTO reports at once with the sequential answer;
    when the fits stop on their iteration limit instead, AUTO still tries the joint fit."""
    model, start, original = setup
    last = original.contacts[-1]
    targets = targets_from_moves(original, {("end", last.index): last.end_position + [0.02, 0.0, 0.0]})
    joint_runs = spy(monkeypatch, driver, "fit_joint")
    auto = refit(model, start, BASE, [], DURATION, original, targets, RefitOptions(mode="auto"))
    assert auto.messages and joint_runs == []
    seq = refit(model, start, BASE, [], DURATION, original, targets, RefitOptions(mode="sequential"))
    assert [(p.kappa, p.damping) for p in auto.segments] == [(p.kappa, p.damping) for p in seq.segments]
    refit(model, start, BASE, [], DURATION, original, targets, RefitOptions(mode="auto", max_iterations=1))
    assert joint_runs == [1]


def test_lockstep_derivatives_keep_the_default_tolerance_under_a_draft_model(setup):
    """A Draft model (rtol 1e-6) integrates its residuals at 1e-6 but its lockstep derivatives
    at the default tolerance: the same members as a default model's, bit for bit, where a
    1e-6 batch would be several times off in the rows friction drives."""
    model, start, original = setup
    draft = BounceModel(model.body, model.colliders, model.gravity, rtol=DRAFT_RTOL)
    state = model.flight_state(start, model.next_contact(start, DURATION))
    members = [ContactParams(2.5e5 * np.exp(e), 0.5, friction=0.5) for e in (0.0, 1e-6)]
    (ends_a, _, next_a), (ends_b, _, next_b) = [SegmentRunner(m, 10.0).run_batch(state, members, 0)
                                                for m in (model, draft)]
    np.testing.assert_array_equal(ends_a, ends_b)
    np.testing.assert_array_equal(next_a, next_b)
    phase = draft.contact(state, members[0], 0, 10.0)
    assert not np.array_equal(phase.end.x, model.contact(state, members[0], 0, 10.0).end.x)


def test_unreachable_sideways_drag_is_reported(setup):
    model, start, original = setup
    last = original.contacts[-1]
    moved = {("start", last.index): last.start_position + [0.0, 0.5, 0.0]}
    targets = targets_from_moves(original, moved)
    res = refit(model, start, BASE, [], DURATION, original, targets, RefitOptions(mode="sequential"))
    assert res.messages and any("tilt" in m for m in res.messages)
    bad = [r for r in res.residuals if r["error"] and r["error"] > 1e-3 * res.bounce_length]
    assert len(bad) == len(res.messages)


def test_launch_velocity_and_tilt_reach_a_farther_landing(setup):
    model, start, original = setup
    first = original.contacts[0]
    moved = {("start", 0): first.start_position + [0.15, 0.05, 0.0]}
    targets = targets_from_moves(original, moved, fit_launch_velocity=True, redistribute=False)
    res = refit(model, start, BASE, [], DURATION, original, targets,
                RefitOptions(mode="sequential", fit_launch_velocity=True))
    err = next(r["error"] for r in res.residuals if r["kind"] == "start" and r["contact"] == 0)
    assert err < 1e-3 * res.bounce_length
    assert res.launch_velocity[1] > 0


def test_refit_is_deterministic(setup):
    model, start, original = setup
    last = original.contacts[-1]
    targets = targets_from_moves(original, {("end", last.index): last.end_position + [0.05, 0, 0]})
    a = refit(model, start, BASE, [], DURATION, original, targets, RefitOptions(mode="sequential"))
    b = refit(model, start, BASE, [], DURATION, original, targets, RefitOptions(mode="sequential"))
    assert [(p.kappa, p.damping) for p in a.segments] == [(p.kappa, p.damping) for p in b.segments]


def test_refit_reports_progress_and_can_be_cancelled(setup):
    model, start, original = setup
    last = original.contacts[-1]
    targets = targets_from_moves(original, {("end", last.index): last.end_position + [0.05, 0, 0]})
    seen = []
    refit(model, start, BASE, [], DURATION, original, targets, RefitOptions(mode="joint"),
          progress=lambda f: seen.append(f) or False)
    assert len(seen) >= len(original.contacts) + 2 and seen[-1] == 1.0
    assert all(np.diff(seen) >= 0)
    calls = []
    with pytest.raises(CancelledError):
        refit(model, start, BASE, [], DURATION, original, targets, RefitOptions(mode="joint"),
              progress=lambda f: calls.append(f) or len(calls) == 2)
    assert len(calls) == 2                      # stops at the first cancel
    assert model.contact_memo is None            # the memo is switched off again


def test_cli_refit(tmp_path):
    scene = {"version": 1, "body": {"mesh": {"primitive": "icosphere", "radius": 0.5, "subdivisions": 2},
                                    "mass": 1.0},
             "initial": {"position": [0, 0, 1.2], "velocity": [1, 0, 0]},
             "contact": {"kappa": 2.5e5, "damping": 0.5}, "time": {"duration": 1.5, "fps": 24}}
    (tmp_path / "scene.json").write_text(json.dumps(scene))
    (tmp_path / "t.json").write_text(json.dumps(
        {"markers": [{"contact": 1, "kind": "start", "position": [1.9, 0.0, 0.5]}], "mode": "sequential"}))
    cmd = [sys.executable, "-m", "elastic_anim", "refit", str(tmp_path / "scene.json"),
           "--targets", str(tmp_path / "t.json"), "-o", str(tmp_path / "out.json")]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    out = json.loads((tmp_path / "out.json").read_text())
    assert {"segments", "targets", "residuals", "fit", "frames", "contacts"} <= set(out)
    assert out["fit"]["mode"] == "sequential" and len(out["residuals"]) == len(out["targets"])
    (tmp_path / "bad.json").write_text(json.dumps({"markers": [{"contact": 1, "kind": "middle",
                                                                "position": [0, 0, 0]}]}))
    cmd[cmd.index(str(tmp_path / "t.json"))] = str(tmp_path / "bad.json")
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 2 and "markers[0].kind" in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("mode", ["sequential", "joint"])
def test_refit_under_the_paper_model(mode):
    """The refit works the same on the PAPER model (its own contact loop and state size)."""
    v, f = icosphere(0.5, 2)
    model = BounceModel(ElasticBody(v, f, mass=1.0), [PlaneCollider()], (0, 0, -9.81), contact_model="paper")
    start = initial_state([0, 0, 1.2], [1.0, 0, 0], [1, 0, 0, 0], [0, 0, 0])
    original = run(model, start, BASE, [], DURATION)
    truth = [ContactParams(2.5e5 * f, d) for f, d in [(1.6, 0.2), (0.7, 1.0), (1.2, 0.3), (1.0, 0.6)]]
    targets = marker_targets(run(model, start, BASE, truth, DURATION), len(original.contacts))
    res = refit(model, start, BASE, [], DURATION, original, targets, RefitOptions(mode=mode))
    assert max(r["error"] for r in res.residuals) < 1e-3 * res.bounce_length, res.messages
    assert res.segments[0].kappa == pytest.approx(truth[0].kappa, rel=0.02)


def test_fit_friction_reaches_markers_moved_along_the_floor(setup):
    """RIGID: bounces with other friction (and stiffness) land elsewhere along the floor; a
    refit with ``fit_friction`` reaches those markers, lowering the friction of bounce 0.
    Its markers do not pin mu down alone (kappa, R and mu trade against each other within
    the tolerance: at rtol 1e-6 the fit landed near the truth 0.15, at 1e-8 on 0.33 with the
    markers as close), so the test asks for the direction, not the value."""
    model, start, original = setup
    truth = [ContactParams(2.5e5 * f, 0.5, friction=mu) for f, mu in [(1.3, 0.15), (0.9, 0.9), (1.1, 0.3)]]
    targets = marker_targets(run(model, start, BASE, truth, DURATION), len(original.contacts))
    res = refit(model, start, BASE, [], DURATION, original, targets,
                RefitOptions(mode="sequential", fit_friction=True))
    errs = [r["error"] for r in res.residuals]
    print(f"fit_friction: worst marker error {max(errs) / res.bounce_length:.1e} bounce lengths, "
          f"mu_0 = {res.segments[0].friction:.3f}")
    assert max(errs) < 1e-3 * res.bounce_length, res.messages
    assert 0.1 < res.segments[0].friction < 0.45        # less grip than the base 0.5


def test_cli_refit_output_simulates_again_to_the_reported_residuals(tmp_path):
    """The refit's ``scene`` (fitted segments with tilt and friction, its launch velocity) run
    by ``simulate`` reaches the targets with the residuals the refit reported."""
    scene = {"version": 1, "body": {"mesh": "ball.obj", "mass": 1.0},
             "initial": {"position": [0, 0, 1.2], "velocity": [1, 0, 0]},
             "contact": {"kappa": 2.5e5, "damping": 0.5}, "time": {"duration": 1.5, "fps": 24}}
    v, f = icosphere(0.5, 2)
    trimesh.Trimesh(v, f).export(tmp_path / "ball.obj")
    (tmp_path / "scene.json").write_text(json.dumps(scene))
    (tmp_path / "t.json").write_text(json.dumps(
        {"markers": [{"contact": 1, "kind": "end", "position": [2.3, 0.05, 0.5]}],
         "fit_launch_velocity": True, "max_deflection_deg": 8, "fit_friction": True}))
    cmd = [sys.executable, "-m", "elastic_anim", "refit", str(tmp_path / "scene.json"),
           "--targets", str(tmp_path / "t.json"), "-o", str(tmp_path / "out.json"), "-q"]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    out = json.loads((tmp_path / "out.json").read_text())
    assert any(any(a != 0.0 for a in s["tilt_deg"]) for s in out["segments"])   # the tilt is used
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "again.json").write_text(json.dumps(out["scene"]))
    p = subprocess.run([sys.executable, "-m", "elastic_anim", "simulate", str(elsewhere / "again.json"),
                        "-o", str(elsewhere / "o.json"), "-q"], capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    again = json.loads((elsewhere / "o.json").read_text())
    got = {("start", c["index"]): c["start_position"] for c in again["contacts"]}
    got.update({("end", c["index"]): c["end_position"] for c in again["contacts"]})
    for r, t in zip(out["residuals"], out["targets"]):
        assert (r["kind"], r["contact"]) == (t["kind"], t["contact"])
        err = np.linalg.norm(np.subtract(got[(t["kind"], t["contact"])], t["position"]))
        assert err == pytest.approx(r["error"], abs=1e-9)
