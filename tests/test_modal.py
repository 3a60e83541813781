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


def _modal_operator(zenith, context, output, cancel_at=None, cancel_after_levels=None):
    """Run ZENITH_OT_bake.modal on a stand-in `self` until it returns, feeding timer events (and
    one Esc when stage `cancel_at` is on the worker, or once `cancel_after_levels` levels of the
    refining bake are shown). Returns (status, recorder, job, worker threads); the job's `shown`
    lists (level name, estimate, first page) of every level the materials showed."""
    from bl_ext.user_default.zenith.addon.bake import BakeJob
    from bl_ext.user_default.zenith.kernels import progressive
    from bl_ext.user_default.zenith.operators.bake import ZENITH_OT_bake

    recorder = _Recorder()
    job = BakeJob(context, None, output, goal=progressive.Goal())
    job.shown = []
    show = job.show_level

    def show_level(level):
        show(level)
        job.shown.append((level.name, level.estimate, level.result.pages[0].copy()))

    job.show_level = show_level
    op = types.SimpleNamespace(job=job, stage=0, thread=None, error=None, shown=None,
                               cancel_requested=False, timer=object(), report=recorder.report,
                               _stages=ZENITH_OT_bake._stages, _on_worker=ZENITH_OT_bake._on_worker)
    for name in ("_worker", "_end", "_show_latest", "_status", "_keep_shown"):
        setattr(op, name, getattr(ZENITH_OT_bake, name).__get__(op))
    fake_context = types.SimpleNamespace(
        window_manager=types.SimpleNamespace(event_timer_remove=lambda timer: None),
        workspace=types.SimpleNamespace(status_text_set=recorder.status.append))
    timer, esc = types.SimpleNamespace(type="TIMER"), types.SimpleNamespace(type="ESC")
    workers = set()
    for _ in range(100000):
        event = timer
        if cancel_at is not None and op.thread is not None and op._stages[op.stage] == cancel_at:
            event = esc
        if cancel_after_levels is not None and len(job.shown) >= cancel_after_levels:
            event, cancel_at, cancel_after_levels = esc, None, None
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


def test_the_modal_bake_refines_in_place_on_a_worker_and_matches_the_blocking_bake(zenith, empty_scene, tmp_path):
    """Pressing Bake: the stages run on a worker, the materials show the first light and then
    each finer level in its place (the image changes, the bake's error estimate falls, shown in
    the status bar), and the end is the blocking progressive bake's light."""
    from bl_ext.user_default.zenith.addon.bake import BakeJob
    from bl_ext.user_default.zenith.kernels import progressive

    small_room()
    add_light("AREA_DISK")
    bpy.context.scene.zenith.bounces = 2
    status, recorder, job, workers = _modal_operator(zenith, bpy.context, str(tmp_path / "modal"))
    assert status == {"FINISHED"}, recorder.reports
    assert workers and threading.get_ident() not in workers  # unwrap and trace ran off the main thread
    assert any(text and "%" in text for text in recorder.status if text)  # the status bar showed progress
    assert any(text and "from converged" in text for text in recorder.status if text)
    assert recorder.status[-1] is None  # and was cleared
    names = [name for name, _, _ in job.shown]
    assert len(names) >= 3 and names[0] == "first light", names
    estimates = [estimate for _, estimate, _ in job.shown]
    assert estimates[-1] < estimates[0]
    assert not np.array_equal(job.shown[0][2], job.shown[-1][2])  # the image changed in place
    np.testing.assert_array_equal(job.shown[-1][2], job.result.pages[0])
    blocking = BakeJob(bpy.context, None, str(tmp_path / "blocking"), goal=progressive.Goal())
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


def test_esc_once_light_is_shown_keeps_the_last_level_in_the_materials(zenith, empty_scene, tmp_path):
    """Esc after the first level is shown stops the refinement and keeps that light: the bake
    finishes with the shown level's pages in the lightmap and says so; its UVs stay."""
    from bl_ext.user_default.zenith.addon import exr

    small_room()
    add_light("AREA_DISK")
    bpy.context.scene.zenith.bounces = 2
    status, recorder, job, _ = _modal_operator(zenith, bpy.context, str(tmp_path), cancel_after_levels=1)
    assert status == {"FINISHED"}, recorder.reports
    assert any("WARNING" in kinds and "kept" in text for kinds, text in recorder.reports), recorder.reports
    kept = exr.read_exr(str(tmp_path / "Scene_lightmap.1001.exr"))
    assert len(job.shown) < 5  # it stopped before the last level
    np.testing.assert_allclose(kept[..., :3], job.shown[-1][2][..., :3], rtol=1e-3, atol=1e-4)  # half floats
    assert job.result.stats["error_estimate"] == job.shown[-1][1]
    assert all("Lightmap" in ob.data.uv_layers for ob in bpy.data.objects if ob.type == "MESH")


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
