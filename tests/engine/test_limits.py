"""Limits: the cost estimates, the checks' messages, the budgets, and every extreme input a
user reported ends quickly with exit 2 and one line (checked on the real command line in a
child process under a hard time and memory cap)."""

import json
import math

import numpy as np
import pytest

from elastic_anim import limits
from elastic_anim.dynamics import ContactParams
from elastic_anim.errors import ParameterError, SimulationError
from elastic_anim.scene import parse_scene

from cli_runner import run_cli

#: What the issue asks of every extreme input: seconds and peak resident bytes.
ENDS_WITHIN = 15.0
PEAK_MEMORY = 2 * 1024 ** 3

BASE = {"version": 1, "body": {"mesh": {"primitive": "icosphere", "radius": 0.5, "subdivisions": 3},
                                "mass": 1.0},
        "initial": {"position": [0, 0, 1.5]}, "contact": {"kappa": 2.5e5, "damping": 0.0},
        "time": {"duration": 3, "fps": 24}}


def scene(**patch):
    """BASE with dotted-path overrides, e.g. ``scene(**{"time.fps": 1e7})``."""
    d = json.loads(json.dumps(BASE))
    for path, value in patch.items():
        *head, last = path.split(".")
        node = d
        for k in head:
            node = node.setdefault(k, {})
        node[last] = value
    return d


def test_estimates_follow_their_formulas():
    assert limits.contact_time(1.0, 2.5e5, 0.5) == pytest.approx(math.sqrt(1.0 / (2.5e5 * math.pi * 0.25)))
    assert limits.damping_time(2.0, 3.0, 1.0) == pytest.approx(0.5)
    assert limits.damping_time(2.0, 0.0) == math.inf
    assert limits.frame_count(2.0, 24.0) == 49
    assert limits.step_count(1.0, 1e-3) == pytest.approx(1.0 / (limits.STABILITY * 1e-3))
    assert limits.step_count(10.0, 1.0) == pytest.approx(10.0 / limits.LONGEST_STEP)
    assert limits.step_count(1.0, 1e-3, rtol=1e-11) == pytest.approx(10 * limits.step_count(1.0, 1e-3))


def test_frames_message_says_the_estimate_and_what_to_change():
    with pytest.raises(ParameterError, match=r"^time: 100 s at 1e\+07 fps is 1e\+09 frames \(1.4e\+03 GB\); "
                                             r"at most 1e\+06 frames per bake: lower fps or the duration$"):
        limits.check_frames(100.0, 1e7)
    assert limits.check_frames(3.0, 24.0) == 73


def test_memory_budget_of_the_estimates():
    with limits.budget(None, 10 * 1024 ** 2):
        with pytest.raises(ParameterError, match=r"1e\+05 frames need about 143 MB, more than the 10 MB"):
            limits.check_frames(100.0, 1000.0)
    assert limits.memory_limit() == limits.DEFAULT_MEMORY_LIMIT
    assert limits.check_frames(100.0, 1000.0) == 100_001


def test_dynamics_checks_name_the_input_to_change():
    base = [ContactParams(2.5e5, 0.0)]
    assert limits.check_dynamics(1.0, 0.5, base, 0.0, 3.0) == 0.0        # undamped: bounces
    assert 0 < limits.check_dynamics(1.0, 0.5, [ContactParams(2.5e5, 5.0)], 0.0, 60.0) < limits.MAX_STEPS
    with pytest.raises(ParameterError, match=r"^mass: a 1e-30 kg body .*2.26e-18 s time scale"):
        limits.check_dynamics(1e-30, 0.5, base, 0.0, 3.0)
    with pytest.raises(ParameterError, match=r"^damping: damping 1e\+30 N s/m on a 1 kg body damps "
                                             r"in 1e-30 s .*lower damping to at most 2.1e\+05"):
        limits.check_dynamics(1.0, 0.5, [ContactParams(2.5e5, 1e30)], 0.0, 3.0)
    # the largest damping it names is accepted
    assert limits.check_dynamics(1.0, 0.5, [ContactParams(2.5e5, 2.1e5)], 0.0, 3.0) <= limits.MAX_STEPS
    # a segment's constants count as much as the base's
    with pytest.raises(ParameterError, match="damping"):
        limits.check_dynamics(1.0, 0.5, base + [ContactParams(2.5e5, 1e12)], 0.0, 3.0)


def test_scene_check_uses_json_paths():
    s = parse_scene(scene(**{"contact.damping": 1e30}))
    with pytest.raises(ParameterError, match=r"^contact.damping: "):
        limits.check_scene(s)
    limits.check_scene(parse_scene(scene()))


def test_time_budget_raises_a_typed_error():
    with pytest.raises(SimulationError, match=r"longer than the 0.2 s time budget"):
        with limits.budget(0.2, None):
            while True:
                pass


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_time_budget_ends_the_run_after_an_alarm_dropped_in_a_finaliser():
    """Python prints and drops an exception raised inside ``__del__`` (numba's compiler frees
    its objects that way). An alarm that lands there is lost, yet the simulation's own clock
    checks still end the run with the budget's error."""
    import time

    from elastic_anim.dynamics import simulate
    from elastic_anim.scene import parse_scene

    class SlowFinaliser:
        def __del__(self):
            end = time.perf_counter() + 0.4       # the alarm (at 0.2 s) lands in here
            while time.perf_counter() < end:
                pass

    s = parse_scene(scene(**{"time.duration": 30.0}))
    with pytest.raises(SimulationError, match=r"longer than the 0.2 s time budget"):
        with limits.budget(0.2, None):
            SlowFinaliser()
            simulate(s.body, **s.simulate_kwargs())
    simulate(s.body, **{**s.simulate_kwargs(), "duration": 0.5})     # the budget has ended


def test_memory_budget_turns_memory_error_into_a_typed_error():
    with pytest.raises(SimulationError, match=r"more than the 1.5 GB memory budget"):
        with limits.budget(None, 1.5 * limits.GB):
            np.ones(10 ** 9)
    np.ones(10 ** 7)            # restored


def _write(tmp_path, data, name="scene.json"):
    path = tmp_path / name
    path.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return str(path)


#: The inputs of the report: each must end within 15 s, exit 2, one line on stderr.
REPORTED = {
    "fps_1e7": (scene(**{"time.duration": 100, "time.fps": 1e7}), r"^time: 100 s at 1e\+07 fps is 1e\+09 frames"),
    "duration_1e9": (scene(**{"time.duration": 1e9}), r"^time: 1e\+09 s at 24 fps is 2.4e\+10 frames"),
    "mass_1e-30": (scene(**{"body.mass": 1e-30}), r"^body.mass: a 1e-30 kg body"),
    "damping_1e30": (scene(**{"contact.damping": 1e30}), r"^contact.damping: damping 1e\+30 N s/m"),
    "nan_string": (scene(**{"body.mass": "NaN"}), r"^body.mass: must be a finite number"),
    "subdivisions_12": (scene(**{"body.mesh.subdivisions": 12}), r"subdivisions: must be an integer"),
    "kappa_1e-30": (scene(**{"contact.kappa": 1e-30}), r"sank through"),
    "mass_1e30": (scene(**{"body.mass": 1e30}), r"sank through"),
}


@pytest.mark.parametrize("case", sorted(REPORTED))
def test_reported_inputs_end_quickly_with_one_line(tmp_path, case):
    data, message = REPORTED[case]
    out = run_cli(["simulate", _write(tmp_path, data), "-o", str(tmp_path / "out.json")], timeout=ENDS_WITHIN)
    assert not out.killed and out.seconds < ENDS_WITHIN
    assert out.rc == 2, out.stderr
    lines = out.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("elastic_anim: error: ")
    assert __import__("re").search(message, lines[0][len("elastic_anim: error: "):]), lines[0]
    assert out.peak_bytes < PEAK_MEMORY
    assert not (tmp_path / "out.json").exists()


def test_huge_contact_index_in_targets(tmp_path):
    targets = {"markers": [{"contact": 10 ** 9, "kind": "end", "position": [0, 0, 0]}]}
    out = run_cli(["refit", _write(tmp_path, scene()), "--targets", _write(tmp_path, targets, "t.json"),
                   "-o", str(tmp_path / "out.json")], timeout=ENDS_WITHIN)
    assert out.rc == 2 and len(out.stderr.splitlines()) == 1 and out.seconds < ENDS_WITHIN


def test_time_limit_flag_ends_a_long_run(tmp_path):
    # a body resting on its floor for 500 s: about 3 s uninterrupted at 10242 vertices here
    # (the run must outlast the 1 s budget on a faster machine too)
    data = scene(**{"time.duration": 500, "contact.damping": 5.0, "body.mesh.subdivisions": 5})
    out = run_cli(["simulate", _write(tmp_path, data), "-o", str(tmp_path / "out.json"),
                   "--time-limit", "1"], timeout=ENDS_WITHIN)
    assert out.rc == 2 and out.seconds < 5.0
    assert out.stderr.startswith("elastic_anim: error: the run took longer than the 1 s time budget")
    assert not (tmp_path / "out.json").exists()


def test_memory_limit_flag_refuses_the_estimate(tmp_path):
    data = scene(**{"time.duration": 100, "time.fps": 1000})
    out = run_cli(["simulate", _write(tmp_path, data), "-o", str(tmp_path / "out.json"),
                   "--memory-limit", "0.1"])
    assert out.rc == 2, out.stderr
    assert "more than the 102 MB memory budget: lower fps or the duration" in out.stderr
