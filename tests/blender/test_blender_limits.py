"""Limits in Blender: the command line's estimates and messages, checked before anything is
written; the time and memory budgets of the add-on's preferences. A refused bake reports an
error and changes nothing."""

import os
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import bpy

from robust_helpers import assert_same, ball, mod, scene_state, select_only

#: A refused bake must answer within this many seconds (it is refused before integrating).
REFUSE_SECONDS = 15.0


def _prefs():
    return bpy.context.preferences.addons[mod("ui.preferences").ADDON_PACKAGE].preferences


@pytest.fixture
def prefs(ext):
    p = _prefs()
    saved = p.time_limit, p.memory_limit
    yield p
    p.time_limit, p.memory_limit = saved


def _tiny_mass(obj):
    obj.elastic_anim["mass"] = 1e-30          # an ID property: RNA's range is not applied
    obj.elastic_anim.damping = 0.0            # else the damping time m/R is the shorter one
    return r"'Ball': Mass: a 1e-30 kg body .* time scale .*raise the mass, lower kappa"


def _sticky(obj):
    obj.elastic_anim["damping"] = 1e30
    return r"'Ball': Damping \(R\): damping 1e\+30 N s/m .*sticks.*lower damping to at most"


def _million_frames(obj):
    obj.elastic_anim.use_scene_range = False
    obj.elastic_anim["frame_start"], obj.elastic_anim["frame_end"] = 1, 2_000_000_000
    return r"'Ball': Frame range: .* frames .*at most 1e\+06 frames per bake"


def _undamped_long(obj):
    obj.elastic_anim.damping = 0.0
    obj.elastic_anim.air_drag = 0.0
    obj.elastic_anim.use_scene_range = False
    obj.elastic_anim["frame_start"], obj.elastic_anim["frame_end"] = 1, 480_001     # 20000 s
    return (r"'Ball': Frame range: without damping or air drag the body keeps bouncing on the "
            r"collider at .* m/s, one bounce every .* s: 2e\+04 s is about .* contacts \(at most "
            r"1e\+04 per run.*add damping or air drag")


CASES = {"tiny_mass": _tiny_mass, "sticky": _sticky, "million_frames": _million_frames,
         "undamped_long": _undamped_long}


@pytest.mark.parametrize("case", sorted(CASES))
def test_extreme_settings_are_refused_and_change_nothing(ext, scene, case):
    other = ball("Other", (10.0, 0.0, 2.0))
    assert bpy.ops.elastic_anim.bake(object_name="Other") == {'FINISHED'}
    obj = ball("Ball", (0.0, 0.0, 2.0))
    message = CASES[case](obj)
    select_only(obj)
    before = scene_state()
    t0 = time.perf_counter()
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.elastic_anim.bake()
    assert time.perf_counter() - t0 < REFUSE_SECONDS
    assert_same(before, scene_state())
    assert other.elastic_anim.bake.baked


def test_preferences_have_the_command_line_defaults(ext, engine, prefs):
    limits = engine.limits
    assert prefs.time_limit == pytest.approx(limits.DEFAULT_TIME_LIMIT)
    assert prefs.memory_limit == pytest.approx(limits.DEFAULT_MEMORY_LIMIT / limits.GB)


def test_memory_budget_refuses_before_writing(ext, scene, prefs):
    obj = ball("Ball", (0.0, 0.0, 2.0), deform=True)
    prefs.memory_limit = 1e-4                  # 100 kB: less than the shape keys need
    select_only(obj)
    before = scene_state()
    with pytest.raises(RuntimeError, match=r"'Ball': Memory Limit: 48 frames of 42-vertex "
                                           r"shape keys need about .* memory budget"):
        bpy.ops.elastic_anim.bake()
    assert_same(before, scene_state())
    prefs.memory_limit = 4.0
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}


def test_time_budget_ends_the_bake_and_changes_nothing(ext, scene, prefs):
    obj = ball("Ball", (0.0, 0.0, 2.0))
    prefs.time_limit = 1e-6
    select_only(obj)
    before = scene_state()
    with pytest.raises(RuntimeError, match=r"took longer than the 1e-06 s time budget"):
        bpy.ops.elastic_anim.bake()
    assert_same(before, scene_state())


#: How long past its budget a bake may take to stop (the engine's numpy call under way ends
#: first, then the take-back), s.
STOP_SLACK = 4.0


def test_time_budget_ends_one_long_contact(ext, scene, prefs):
    """A body resting on its floor for 1000 s is one contact phase of ~6e4 steps (about
    0.8 s of engine work with the compiled contact loop, a minute without): a quarter-second
    budget ends it from inside the phase, not at its end."""
    if not mod("operators.bake.watchdog").ASYNC_RAISE_SAFE:
        pytest.skip("Python 3.13: the watchdog is off, the budget is checked between phases")
    obj = ball("Ball", (0.0, 0.0, 1.0))                   # touching the floor: it rests
    obj.elastic_anim.use_scene_range = False
    obj.elastic_anim["frame_start"], obj.elastic_anim["frame_end"] = 1, 24_000
    prefs.time_limit = 0.25
    select_only(obj)
    before = scene_state()
    t0 = time.perf_counter()
    with pytest.raises(RuntimeError, match=r"'Ball': the bake took longer than the 0.25 s time budget"):
        bpy.ops.elastic_anim.bake()
    assert time.perf_counter() - t0 < 0.25 + STOP_SLACK
    assert_same(before, scene_state())


def test_watchdog_raises_in_its_thread_and_disarms(ext):
    watchdog_mod = mod("operators.bake.watchdog")
    if not watchdog_mod.ASYNC_RAISE_SAFE:
        dog = watchdog_mod.Watchdog(0.2, time.perf_counter())
        dog.arm()                    # not armed on this Python: nothing arrives
        time.sleep(0.4)
        dog.disarm()
        return
    error = mod("elastic_anim.errors").SimulationError
    # armed inside the block: the exception arrives at any bytecode after arm(), and a slow
    # machine must not see it before pytest.raises is in place
    with pytest.raises(error, match="0.2 s time budget"):
        dog = watchdog_mod.Watchdog(0.2, time.perf_counter())
        t0 = time.perf_counter()
        dog.arm()
        while time.perf_counter() - t0 < 5.0:
            pass
    assert time.perf_counter() - t0 < 1.0
    dog.disarm()
    calm = watchdog_mod.Watchdog(0.2, time.perf_counter())
    calm.arm()
    calm.disarm()
    time.sleep(0.4)                  # nothing arrives after disarm
    assert watchdog_mod.Watchdog(0.0, 0.0).arm() is None      # no budget: nothing armed


# --------------------------------------------------------------------------- many objects
#: Objects of the load test (bench/bench_many.py measures 200).
MANY = 20


def _many():
    objs = [ball(f"M{i:02d}", (3.0 * (i % 5), 3.0 * (i // 5), 2.0)) for i in range(MANY)]
    select_only(*objs, active=objs[0])
    return objs


def test_many_objects_bake_in_one_undo_step(ext, scene):
    objs = _many()
    bpy.ops.ed.undo_push(message="before the bake")
    before = scene_state()
    assert bpy.ops.elastic_anim.bake('EXEC_DEFAULT', True) == {'FINISHED'}
    assert all(bpy.data.objects[o.name].elastic_anim.bake.baked for o in objs)
    assert bpy.ops.ed.undo() == {'FINISHED'}           # one step back: none is baked
    assert_same(before, scene_state())


def test_many_objects_are_written_one_by_one(ext, scene, monkeypatch):
    """Each object's results are dropped once written: at every write one object holds them."""
    objs = _many()
    job_cls = mod("operators.bake.job").BakeJob
    real = job_cls.write_item
    held = []

    def write_item(self, item):
        held.append(sum(it.result is not None for it in self.items))
        real(self, item)
    monkeypatch.setattr(job_cls, "write_item", write_item)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    assert held == [1] * MANY
    assert all(bpy.data.objects[o.name].elastic_anim.bake.baked for o in objs)


def test_many_objects_engine_error_late_takes_back_the_written(ext, scene, monkeypatch):
    """An engine error in the last object: the objects already written are taken back."""
    objs = _many()
    pipeline = mod("operators.pipeline")
    real = pipeline.simulate
    errors = mod("elastic_anim.errors")

    def simulate(inputs, progress=None):
        if inputs.object_name == objs[-1].name:
            raise errors.SimulationError("the body sank through the floor")
        return real(inputs, progress)
    monkeypatch.setattr(pipeline, "simulate", simulate)
    before = scene_state()
    with pytest.raises(RuntimeError, match=rf"'{objs[-1].name}': the body sank"):
        bpy.ops.elastic_anim.bake()
    assert_same(before, scene_state())
    assert not any(bpy.data.objects[o.name].elastic_anim.bake.baked for o in objs)


def test_many_objects_cancel_changes_nothing(ext, scene, monkeypatch):
    _many()
    before = scene_state()
    bake_mod = mod("operators.bake.operator")
    base = bake_mod.Progress

    class StopHalfway(base):
        def __call__(self, fraction):
            result = base.__call__(self, fraction)
            if fraction > 0.5:
                self.cancelled = True
                return True
            return result
    monkeypatch.setattr(bake_mod, "Progress", StopHalfway)
    assert bpy.ops.elastic_anim.bake() == {'CANCELLED'}
    assert_same(before, scene_state())


def test_many_objects_over_the_memory_budget_change_nothing(ext, scene, prefs):
    objs = _many()
    need = mod("elastic_anim.limits").bake_memory(48, len(objs[0].data.vertices), False, 0)
    prefs.memory_limit = need * (MANY - 0.5) / mod("elastic_anim.limits").GB
    before = scene_state()
    with pytest.raises(RuntimeError, match=rf"the {MANY} objects need about .*, more than"):
        bpy.ops.elastic_anim.bake()
    assert_same(before, scene_state())


# --------------------------------------------------------------------------- settings fuzz
#: Settings examples in CI (the suite runs on five Blenders); ELASTIC_ANIM_FUZZ_EXAMPLES raises
#: it (e.g. 300).
CI_SETTINGS_EXAMPLES = 16
SETTINGS_EXAMPLES = max(int(os.environ.get("ELASTIC_ANIM_FUZZ_EXAMPLES", 0)), CI_SETTINGS_EXAMPLES)
#: The time budget (s) of the fuzzed bakes: each must end by itself well within the test.
FUZZ_TIME_LIMIT = 5.0
#: Share of the examples that must reach the simulation (a flight or contact was computed;
#: measured 46 of 60, and 11 of 16 in CI).
REACHED_FLOOR = 0.6
SETTINGS_OUTCOMES = []
#: Plausible ranges (exponents of ten) of the fuzzed settings: what an artist types; the
#: other examples take any magnitude from 1e-30 to 1e30.
PLAUSIBLE = {"mass": (-3, 3), "kappa": (2, 8), "damping": (-3, 2), "air_drag": (-3, 1)}


def _magnitude():
    return st.builds(lambda s, m, e: s * m * 10.0 ** e, st.sampled_from([1.0, 1.0, -1.0]),
                     st.floats(1.0, 9.99), st.integers(-30, 30))


def _setting(name):
    low, high = PLAUSIBLE[name]
    plausible = st.builds(lambda e: 10.0 ** e, st.floats(low, high))
    return st.tuples(st.just(name), st.one_of(plausible, plausible, plausible, _magnitude()))


def _velocity():
    """A launch velocity (m/s): mostly what an artist types, now and then any magnitudes."""
    typed = st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3)
    extreme = st.lists(st.one_of(st.floats(-5.0, 5.0), _magnitude()), min_size=3, max_size=3)
    return st.one_of(typed, typed, typed, extreme)


@settings(max_examples=SETTINGS_EXAMPLES, deadline=None, derandomize=True, database=None,
          suppress_health_check=list(HealthCheck))
@given(st.lists(st.sampled_from(sorted(PLAUSIBLE)).flatmap(_setting), min_size=1, max_size=3),
       _velocity(), st.integers(2, 1200))
def _fuzzed_settings_bake(values, velocity, frames):
    bpy.context.scene.frame_end = frames
    obj = ball("Fuzz", (0.0, 0.0, 2.0))
    for name, value in values:
        obj.elastic_anim[name] = value            # ID properties: RNA's ranges are not applied
    obj.elastic_anim["initial_velocity"] = velocity
    select_only(obj)
    before = scene_state()
    t0 = time.perf_counter()
    REACHED.clear()
    try:
        bpy.ops.elastic_anim.bake()
        ok = True
    except RuntimeError as err:
        assert str(err).startswith("Error: ") and "Traceback" not in str(err)
        if os.environ.get("ELASTIC_ANIM_FUZZ_VERBOSE"):
            print("refused:", values, velocity, frames, str(err)[:160])
        assert_same(before, scene_state())
        ok = False
    assert time.perf_counter() - t0 < REFUSE_SECONDS
    SETTINGS_OUTCOMES.append((ok, ok or bool(REACHED)))
    bpy.data.objects.remove(obj)


#: Set when the engine computes a flight or contact phase (see ``_mark_reached``).
REACHED = []


def _mark_reached(monkeypatch):
    """Wrap the installed engine's BounceModel phases so an example says it was simulated."""
    model = mod("elastic_anim.dynamics").BounceModel
    for name in ("contact", "contact_batch", "next_contact", "flight"):
        inner = getattr(model, name)

        def marked(self, *args, _inner=inner, **kwargs):
            REACHED.append(True)
            return _inner(self, *args, **kwargs)
        monkeypatch.setattr(model, name, marked)


def test_fuzzed_settings_bake_or_refuse_quickly(ext, scene, prefs, monkeypatch):
    prefs.time_limit = FUZZ_TIME_LIMIT
    _mark_reached(monkeypatch)
    SETTINGS_OUTCOMES.clear()
    _fuzzed_settings_bake()
    baked = sum(ok for ok, _ in SETTINGS_OUTCOMES)
    reached = sum(r for _, r in SETTINGS_OUTCOMES)
    print(f"fuzz settings: {len(SETTINGS_OUTCOMES)} bakes, {reached} reached the simulation, {baked} baked")
    assert len(SETTINGS_OUTCOMES) >= SETTINGS_EXAMPLES // 2
    assert reached >= REACHED_FLOOR * len(SETTINGS_OUTCOMES)
