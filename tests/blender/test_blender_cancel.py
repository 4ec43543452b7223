"""Cancel, Ctrl-C, failed writes and the modal (Esc) bake leave the scene as it was.
"""

import os
import threading

import pytest

import bpy

from robust_helpers import assert_same, baked_keys, ball, mod, scene_state, select_only

# --------------------------------------------------------------------------- cancel

class _StopAt:
    """A Progress that cancels (or raises) once the bake passes ``fraction``."""

    def __init__(self, base, fraction, raise_interrupt=False):
        self.base, self.fraction, self.raise_interrupt = base, fraction, raise_interrupt
        self.hit = []

    def __call__(self, context, *args, **kw):
        outer = self
        cls = type("StopAtProgress", (self.base,), {})

        def call(progress, fraction):
            result = outer.base.__call__(progress, fraction)
            if fraction > outer.fraction:
                outer.hit.append(fraction)
                if outer.raise_interrupt:
                    raise KeyboardInterrupt
                progress.cancelled = True
                return True
            return result
        cls.__call__ = call
        return cls(context, *args, **kw)


@pytest.mark.parametrize("rebake", [False, True], ids=["first", "rebake"])
@pytest.mark.parametrize("where", [0.3, 0.8], ids=["motion", "squash"])
def test_cancelled_bake_changes_nothing(ext, scene, monkeypatch, rebake, where, capfd):
    a = ball("A", (0.0, 0.0, 2.0), deform=True)
    b = ball("B", (4.0, 0.0, 2.0), deform=True)
    select_only(a, b, active=a)
    if rebake:
        assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
        a.elastic_anim.kappa = 2.0e4
    before = scene_state()
    bake_mod = mod("operators.bake.operator")
    stop = _StopAt(bake_mod.Progress, where)
    monkeypatch.setattr(bake_mod, "Progress", stop)
    capfd.readouterr()
    assert bpy.ops.elastic_anim.bake() == {'CANCELLED'}
    assert stop.hit and len(stop.hit) == 1                     # stopped where asked
    assert "Bake cancelled; nothing was changed" in capfd.readouterr().out
    assert_same(before, scene_state())


@pytest.mark.parametrize("where", [0.1, 0.7])
def test_keyboard_interrupt_leaves_scene_and_file_untouched(ext, scene, monkeypatch, tmp_path,
                                                            where):
    a = ball("A", (0.0, 0.0, 2.0), deform=True)
    path = str(tmp_path / "farm.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path, copy=True)
    size = os.path.getsize(path)
    before = scene_state()
    bake_mod = mod("operators.bake.operator")
    stop = _StopAt(bake_mod.Progress, where, raise_interrupt=True)
    monkeypatch.setattr(bake_mod, "Progress", stop)
    with pytest.raises(RuntimeError, match="KeyboardInterrupt"):     # the script stops
        bpy.ops.elastic_anim.bake()
        bpy.ops.wm.save_as_mainfile(filepath=path, copy=True)
    assert stop.hit
    assert_same(before, scene_state())
    assert os.path.getsize(path) == size
    assert a.animation_data is None


@pytest.mark.parametrize("error", [RuntimeError, KeyboardInterrupt])
def test_failed_write_is_taken_back(ext, scene, monkeypatch, error):
    """A write that fails half-way (here: the squash write of the second object) leaves
    every object as it was: the first one is taken back too."""
    a = ball("A", (0.0, 0.0, 2.0), deform=True)
    b = ball("B", (4.0, 0.0, 2.0), deform=True)
    smile = b.shape_key_add(name="Basis", from_mix=False)
    assert smile is not None
    select_only(a, b, active=a)
    before = scene_state()
    sk = mod("operators.squash.keys")
    real = sk.write

    def failing(obj, inputs, squash):
        real(obj, inputs, squash)
        if obj.name == "B":
            raise error("boom")
    monkeypatch.setattr(sk, "write", failing)
    with pytest.raises(RuntimeError, match="boom|KeyboardInterrupt"):
        bpy.ops.elastic_anim.bake()
    assert_same(before, scene_state())


def test_sigint_during_write_is_held_back(ext, scene, monkeypatch):
    """A real SIGINT in the middle of the write: the write completes, then Ctrl-C stops."""
    import signal
    a = ball("A", (0.0, 0.0, 2.0))
    pipeline = mod("operators.pipeline")
    real = pipeline.write

    def write(obj, inputs, result):
        os.kill(os.getpid(), signal.SIGINT)
        real(obj, inputs, result)
    monkeypatch.setattr(pipeline, "write", write)
    with pytest.raises(RuntimeError, match="KeyboardInterrupt"):
        bpy.ops.elastic_anim.bake()
    assert a.elastic_anim.bake.baked and a.animation_data.action.name == "EA A"
    assert len(bpy.data.objects["A.end.0"].users_collection) == 1   # markers complete


def test_worker_thread_path_of_the_modal_bake(ext, scene):
    """What the modal bake does (``invoke``/``modal``), without a window: the engine in a
    worker thread, Blender reads served by the main thread's timer, Esc = cancelled."""
    a = ball("A", (0.0, 0.0, 2.0), deform=True)
    b = ball("B", (4.0, 0.0, 2.0))

    def run(cancel_at=None):
        job = mod("operators.bake.job").BakeJob(["A", "B"])
        job.prepare(bpy.context)
        job.gate = mod("operators.bake.threads").Gate(threaded=True)
        progress = mod("operators.progress").Progress(bpy.context, threaded=True)
        error = []

        def work():
            try:
                job.compute(progress)
            except BaseException as err:
                error.append(err)
        thread = threading.Thread(target=work)
        thread.start()
        while thread.is_alive():                      # the modal operator's TIMER events
            job.gate.serve()
            if cancel_at is not None and progress.fraction > cancel_at:
                progress.cancelled = True             # Esc
            thread.join(0.005)
        return job, error

    job, error = run()
    assert not error
    job.commit()
    threaded = {o.name: baked_keys(o) for o in (a, b)}
    blocks = len(a.data.shape_keys.key_blocks)
    bpy.ops.elastic_anim.clear_bake(object_name="A")
    bpy.ops.elastic_anim.clear_bake(object_name="B")
    before = scene_state()
    job, error = run(cancel_at=0.5)
    assert len(error) == 1 and type(error[0]).__name__ == "CancelledError"
    assert_same(before, scene_state())
    select_only(a, b, active=a)
    assert bpy.ops.elastic_anim.bake('INVOKE_DEFAULT') == {'FINISHED'}   # no window: execute
    assert {o.name: baked_keys(o) for o in (a, b)} == threaded
    assert len(a.data.shape_keys.key_blocks) == blocks


class _FakeWindowManager:
    def __init__(self):
        self.calls = []

    def __getattr__(self, name):          # progress_begin/update/end, event_timer_*, modal_...
        def record(*args, **kw):
            self.calls.append(name)
            return object()
        return record


def _modal_operator(bake_mod, context):
    """The bake operator's own methods on a plain object (Blender never calls ``invoke``
    in background mode, so the modal path is driven by hand with fake events)."""
    cls = bake_mod.ELASTIC_ANIM_OT_bake
    methods = {k: v for k, v in vars(cls).items()
               if callable(v) or isinstance(v, staticmethod)}
    reports = []
    op = type("ModalBake", (), methods)()
    op.object_name = ""
    op.report = lambda level, msg: reports.append((set(level).pop(), msg))
    return op, reports


def _fake_context(wm):
    import types
    ctx = bpy.context
    return types.SimpleNamespace(
        window=ctx.window, window_manager=wm, workspace=None, scene=ctx.scene,
        view_layer=ctx.view_layer, active_object=ctx.view_layer.objects.active)


@pytest.mark.parametrize("esc", [False, True], ids=["runs", "esc"])
def test_modal_bake_with_a_window(ext, scene, monkeypatch, esc):
    import types
    bake_mod = mod("operators.bake.operator")
    a = ball("A", (0.0, 0.0, 2.0), deform=True)
    b = ball("B", (4.0, 0.0, 2.0))
    select_only(a, b, active=a)
    assert bpy.ops.elastic_anim.bake() == {'FINISHED'}
    expected = {o.name: baked_keys(o) for o in (a, b)}
    bpy.ops.elastic_anim.clear_bake()
    before = scene_state()
    monkeypatch.setattr(bake_mod, "has_window", lambda context: True)
    monkeypatch.setattr(mod("operators.progress"), "has_window", lambda context: True)
    wm = _FakeWindowManager()
    context = _fake_context(wm)
    op, reports = _modal_operator(bake_mod, context)
    assert op.invoke(context, None) == {'RUNNING_MODAL'}
    assert "modal_handler_add" in wm.calls and "event_timer_add" in wm.calls
    if esc:
        assert op.modal(context, types.SimpleNamespace(type='ESC', value='PRESS')) \
            == {'RUNNING_MODAL'}
    timer = types.SimpleNamespace(type='TIMER', value='NOTHING')
    for _ in range(3000):
        result = op.modal(context, timer)
        if result != {'RUNNING_MODAL'}:
            break
        op.worker.join(0.01)
    assert not op.worker.is_alive()
    assert "event_timer_remove" in wm.calls and "progress_end" in wm.calls
    if esc:
        assert result == {'CANCELLED'}
        assert ('WARNING', "Bake cancelled; nothing was changed") in reports
        assert_same(before, scene_state())
    else:
        assert result == {'FINISHED'}
        assert any(level == 'INFO' and msg.startswith("Baked 2 objects") for level, msg in reports)
        assert {o.name: baked_keys(o) for o in (a, b)} == expected
