"""Bake, Unwrap, Clear and Write Farm Job.

In the UI the heavy stages run on a worker thread while a modal timer keeps
Blender responsive, shows phase and percentage in the status bar, and lets
ESC cancel; headless (no timers, no modal loop) the bake runs blocking.
"""

import threading

import bpy

from ..addon import bake, farm, preview
from ..kernels import progressive
from ..addon.bake import BakeJob
from ..kernels.lightmap import Cancelled
from ..kernels.scene import BakeError


def _fail(operator, error):
    operator.report({"ERROR"}, str(error))
    return {"CANCELLED"}


def _report_bake(operator, job):
    """Each of the job's warnings, then its summary (the status bar and the Info editor)."""
    for warning in job.warnings:
        operator.report({"WARNING"}, warning)
    operator.report({"INFO"}, "Zenith: " + job.summary())


def _goal(scene, refine: bool):
    """The Render panel's Target Error and Time Budget as a progressive.Goal; None (a bake in one
    go) where neither is set and ``refine`` is False."""
    props = scene.zenith
    if not (refine or props.target_error or props.time_budget):
        return None
    return progressive.Goal(props.target_error or None, props.time_budget or None)


class ZENITH_OT_bake(bpy.types.Operator):
    """Bake direct, indirect and sky light into lightmaps for every included mesh object"""

    bl_idname = "zenith.bake"
    bl_label = "Bake Lightmaps"
    bl_options = {"REGISTER"}

    preset: bpy.props.StringProperty(default="", options={"SKIP_SAVE"})
    output: bpy.props.StringProperty(default="", options={"SKIP_SAVE"})

    _stages = ("gather", "unwrap", "apply_uvs_and_snapshot", "trace", "finish")
    _on_worker = {"unwrap", "trace"}

    def execute(self, context):
        try:  # headless: in one go, unless a target or a budget asks for refinement
            job = BakeJob(context, self.preset or None, self.output or None, goal=_goal(context.scene, False))
            job.run_blocking()
        except (BakeError, Cancelled) as error:
            return _fail(self, error)
        _report_bake(self, job)
        return {"FINISHED"}

    def invoke(self, context, event):
        if bpy.app.background:
            return self.execute(context)
        try:  # in the UI the bake refines in place: its first light shows within seconds
            self.job = BakeJob(context, self.preset or None, self.output or None, goal=_goal(context.scene, True))
        except BakeError as error:
            return _fail(self, error)
        self.shown = None
        self.stage = 0
        self.thread = None
        self.error = None
        self.cancel_requested = False
        self.timer = context.window_manager.event_timer_add(0.1, window=context.window)
        context.window_manager.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def _worker(self, name):
        try:
            getattr(self.job, name)(cancelled=lambda: self.cancel_requested)
        except BaseException as error:  # handed to the main thread
            self.error = error

    def _end(self, context, status):
        context.window_manager.event_timer_remove(self.timer)
        context.workspace.status_text_set(None)
        return status

    def _show_latest(self):
        """A new level of the refining bake goes into the materials (main thread only)."""
        latest = getattr(self.job, "latest", None)
        if latest is not None and latest is not getattr(self, "shown", None):
            try:
                self.job.show_level(latest)
                self.shown = latest
            except BaseException as error:
                self.error = error

    def _status(self) -> str:
        shown = getattr(self, "shown", None)
        estimate = f"  about {100 * shown.estimate:.1f}% from converged" if shown is not None else ""
        stop = "Esc keeps it" if shown is not None else "Esc cancels"
        return f"Zenith: {self.job.phase} {100 * self.job.fraction:.0f}%{estimate}  ({stop})"

    def _keep_shown(self, context):
        """Esc (or a failure) once light is shown: the newest level shown is the bake's result."""
        try:
            self.job.keep_latest()
        except BaseException as error:
            self.job.rollback()
            _fail(self, error)
            return self._end(context, {"CANCELLED"})
        self.report({"WARNING"}, f"Zenith: stopped at {self.shown.name}, about {100 * self.shown.estimate:.1f}% "
                                 f"from converged ({self.error or 'Esc'}); that light is kept")
        _report_bake(self, self.job)
        return self._end(context, {"FINISHED"})

    def modal(self, context, event):
        if event.type == "ESC":
            self.cancel_requested = True
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        if self.thread is not None:
            alive = self.thread.is_alive()  # before showing: a finished worker's last level is shown too
            self._show_latest()
            if alive:
                context.workspace.status_text_set(self._status())
                return {"RUNNING_MODAL"}
            self.thread = None
            self.stage += 1
        if self.error is None and self.cancel_requested:
            self.error = Cancelled("cancelled; the scene is as it was")
        if self.error is not None and getattr(self, "shown", None) is not None and self.job.result is None:
            return self._keep_shown(context)
        if self.error is not None:
            self.job.rollback()
            self.report({"ERROR"} if not isinstance(self.error, Cancelled) else {"WARNING"},
                        str(self.error) or "Zenith bake cancelled")
            return self._end(context, {"CANCELLED"})
        if self.stage >= len(self._stages):
            _report_bake(self, self.job)
            return self._end(context, {"FINISHED"})
        name = self._stages[self.stage]
        if name in self._on_worker:
            self.thread = threading.Thread(target=self._worker, args=(name,), daemon=True)
            self.thread.start()
        else:
            try:
                getattr(self.job, name)()
            except BaseException as error:
                self.error = error
            self.stage += 1
        return {"RUNNING_MODAL"}


class ZENITH_OT_unwrap(bpy.types.Operator):
    """Make lightmap UVs for every included object without baking"""

    bl_idname = "zenith.unwrap"
    bl_label = "Unwrap Lightmap UVs"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        try:
            job = BakeJob(context, sky=None)  # UVs only: the sky and its sun stay as they are
        except BakeError as error:
            return _fail(self, error)
        try:
            job.gather()
            job.unwrap()
            job.apply_uvs_and_snapshot()
            job.keep_uvs()
        except BakeError as error:
            job.rollback()
            return _fail(self, error)
        self.report({"INFO"}, f"Zenith: {len(job.layout.pages)} lightmap page(s)")
        return {"FINISHED"}


class ZENITH_OT_shadow_preview(bpy.types.Operator):
    """Show the sun's prefiltered EVSM shadow in the materials before a full bake"""

    bl_idname = "zenith.shadow_preview"
    bl_label = "Sun Shadow Preview"
    bl_options = {"REGISTER", "UNDO"}

    output: bpy.props.StringProperty(default="", options={"SKIP_SAVE"})

    def execute(self, context):
        try:
            path = preview.shadow_preview(context, bake.output_folder(context.scene, self.output or None))
        except BakeError as error:
            return _fail(self, error)
        self.report({"INFO"}, f"Zenith: EVSM preview from {path}")
        return {"FINISHED"}


class ZENITH_OT_clear(bpy.types.Operator):
    """Remove Zenith's lightmaps and put materials and UV maps back as they were"""

    bl_idname = "zenith.clear"
    bl_label = "Clear Lightmaps"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        count = bake.clear(context.scene)
        self.report({"INFO"}, f"Zenith: cleared {count} object(s)")
        return {"FINISHED"}


class ZENITH_OT_farm_job(bpy.types.Operator):
    """Write this level's bake as a render farm job (Open Job Description and Flamenco) in a
    shared folder; the farm's machines open the saved .blend"""

    bl_idname = "zenith.farm_job"
    bl_label = "Write Farm Job"

    directory: bpy.props.StringProperty(subtype="DIR_PATH", description="The job's folder on shared storage")
    tasks: bpy.props.IntProperty(name="Direct Tasks", default=farm.DEFAULT_TASKS, min=1, max=256,
                                 description="Direct-light tasks that can run at once")

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        # Headless Blender never clears is_dirty on save; there only a file must exist.
        if not bpy.data.filepath or (bpy.data.is_dirty and not bpy.app.background):
            return _fail(self, "save the level first: the farm's machines open the saved .blend")
        try:
            folder = farm.write_job({"preset": context.scene.zenith.preset}, bpy.data.filepath,
                                    self.directory, self.tasks, farm.blender_launcher())
        except (BakeError, OSError) as error:
            return _fail(self, error)
        self.report({"INFO"}, f"Zenith: farm job written to {folder} (see docs/farm.md)")
        return {"FINISHED"}


classes = (ZENITH_OT_bake, ZENITH_OT_unwrap, ZENITH_OT_shadow_preview, ZENITH_OT_clear, ZENITH_OT_farm_job)
register, unregister = bpy.utils.register_classes_factory(classes)
