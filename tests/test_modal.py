"""The UI's modal bake: its own modal() code, driven by timer events with the heavy stages on a
worker thread, gives what the blocking bake gives, and Esc mid-bake leaves the scene as it was."""

import threading
import time
import types

import bpy
import numpy as np

from scenes import add_light, box, diffuse_material, small_room
from test_workflow import counts


class _Recorder:
    def __init__(self):
        self.reports, self.status = [], []

    def report(self, kinds, text):
        self.reports.append((set(kinds), text))


def _modal_operator(zenith, context, output, cancel_at=None):
    """Run ZENITH_OT_bake.modal on a stand-in `self` until it returns, feeding timer events (and
    one Esc when stage `cancel_at` is on the worker). Returns (status, recorder, job)."""
    from bl_ext.user_default.zenith.addon.bake import BakeJob
    from bl_ext.user_default.zenith.operators.bake import ZENITH_OT_bake

    recorder = _Recorder()
    op = types.SimpleNamespace(job=BakeJob(context, None, output), stage=0, thread=None, error=None,
                               cancel_requested=False, timer=object(), report=recorder.report,
                               _stages=ZENITH_OT_bake._stages, _on_worker=ZENITH_OT_bake._on_worker)
    op._worker = lambda name: ZENITH_OT_bake._worker(op, name)
    op._end = lambda ctx, status: ZENITH_OT_bake._end(op, ctx, status)
    fake_context = types.SimpleNamespace(
        window_manager=types.SimpleNamespace(event_timer_remove=lambda timer: None),
        workspace=types.SimpleNamespace(status_text_set=recorder.status.append))
    timer, esc = types.SimpleNamespace(type="TIMER"), types.SimpleNamespace(type="ESC")
    workers = set()
    for _ in range(100000):
        event = timer
        if cancel_at is not None and op.thread is not None and op._stages[op.stage] == cancel_at:
            event = esc
        status = ZENITH_OT_bake.modal(op, fake_context, event)
        if op.thread is not None:
            workers.add(op.thread.ident)
        if event is esc:
            assert status == {"PASS_THROUGH"} and op.cancel_requested
            cancel_at = None
            continue
        if status != {"RUNNING_MODAL"}:
            return status, recorder, op.job, workers
        time.sleep(0.005)
    raise AssertionError("the modal bake never finished")


def test_the_modal_bake_runs_its_stages_on_a_worker_and_matches_the_blocking_bake(zenith, empty_scene, tmp_path):
    from bl_ext.user_default.zenith.addon.bake import BakeJob

    small_room()
    add_light("AREA_DISK")
    status, recorder, job, workers = _modal_operator(zenith, bpy.context, str(tmp_path / "modal"))
    assert status == {"FINISHED"}, recorder.reports
    assert workers and threading.get_ident() not in workers  # unwrap and trace ran off the main thread
    assert any(text and "%" in text for text in recorder.status if text)  # the status bar showed progress
    assert recorder.status[-1] is None  # and was cleared
    blocking = BakeJob(bpy.context, None, str(tmp_path / "blocking"))
    blocking.run_blocking()
    for a, b in zip(job.result.pages, blocking.result.pages):
        np.testing.assert_array_equal(a, b)  # same seed, same light


def test_esc_during_the_trace_cancels_and_leaves_the_scene_as_it_was(zenith, empty_scene, tmp_path):
    small_room()
    add_light("AREA_DISK")
    before = counts()
    status, recorder, job, _ = _modal_operator(zenith, bpy.context, str(tmp_path), cancel_at="trace")
    assert status == {"CANCELLED"}
    assert any("WARNING" in kinds for kinds, _ in recorder.reports), recorder.reports
    assert counts() == before
    assert not (tmp_path / "Scene_lightmap.1001.exr").exists()


def test_the_modal_bake_reports_each_of_the_jobs_warnings_as_the_blocking_bake_does(zenith, empty_scene, tmp_path):
    """The UI's bake reports every warning of its job (status bar and Info editor), the same ones
    the blocking bake reports, then its summary: here a glossy object that only casts shadows
    (with bounces) and a metaball, which casts shadows without a lightmap."""
    from bl_ext.user_default.zenith.addon import bake
    from bl_ext.user_default.zenith.operators.bake import ZENITH_OT_bake

    small_room()
    add_light("AREA_DISK")
    varnish = diffuse_material("Varnish")
    varnish.node_tree.nodes["Principled BSDF"].inputs["Metallic"].default_value = 1.0
    shelf = box("Shelf", (1, 0.3, 0.05), (-1, 1.5, 1.5), material=varnish)
    shelf.zenith.shadows_only = True
    crate = box("Crate", (0.3, 0.3, 0.3), (1.5, 1.0, 0.15), material=diffuse_material("Crate"))
    bpy.ops.object.metaball_add(location=(1.0, -1.0, 1.0))
    empty_scene.zenith.bounces = 1

    blocking = _Recorder()
    op = types.SimpleNamespace(preset="", output=str(tmp_path / "blocking"), report=blocking.report)
    assert ZENITH_OT_bake.execute(op, bpy.context) == {"FINISHED"}
    bake.clear(empty_scene)
    status, recorder, job, _ = _modal_operator(zenith, bpy.context, str(tmp_path / "modal"))
    assert status == {"FINISHED"}, recorder.reports
    assert job.settings.bounces == 1  # the Render panel's Bounces

    warnings = [text for kinds, text in recorder.reports if kinds == {"WARNING"}]
    assert warnings == job.warnings == [text for kinds, text in blocking.reports if kinds == {"WARNING"}]
    assert any("Varnish" in w and "specular layer" in w for w in warnings), warnings
    assert any("metaball" in w and "Mball" in w for w in warnings), warnings
    kinds, text = recorder.reports[-1]
    assert kinds == {"INFO"} and text == "Zenith: " + job.summary()
