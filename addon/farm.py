"""Bakes split into tasks for a render farm (kernels.farm's stages): an Open Job Description
template and a Flamenco job type, each task a Zenith command a user could run by hand.

A job's folder (on storage every machine shares) holds farm.json (the bake's options), the
template and its parameters, the Flamenco job type, work/ (the stages' files) and lightmaps/
(the pages, named as a one-machine bake names them); the merge saves the baked level beside them
under the level's own file name.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
from dataclasses import dataclass

import bpy

from ..kernels import farm as stages
from ..kernels.scene import BakeError

STAGES = ("prepare", "direct", "light", "merge")
DEFAULT_TASKS = 4
BLEND = "{{Param.Level}}"
JOB_FILE = "farm.json"
TEMPLATE = "zenith.template.json"
PARAMETERS = "parameters.json"  # the job's parameters: openjd run TEMPLATE -p file://PARAMETERS
FLAMENCO_SCRIPT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "flamenco_zenith_bake.js")


@dataclass
class Launcher:
    """The words that start Zenith on a farm machine; ``blend_after_command``: bin/zenith's order
    (command, then the .blend), else Blender's (the .blend in ``prefix``, at BLEND)."""

    prefix: list
    blend_after_command: bool

    def command(self, blend: str, words: list) -> list:
        prefix = [blend if word == BLEND else word for word in self.prefix]
        if self.blend_after_command:
            return prefix + [words[0], blend] + list(words[1:])
        return prefix + list(words)


@dataclass
class JobFolder:
    """The places in a job's folder."""

    root: str

    @property
    def work(self) -> str:
        return os.path.join(self.root, "work")

    @property
    def lightmaps(self) -> str:
        return os.path.join(self.root, "lightmaps")

    def baked(self, blend: str) -> str:
        return os.path.join(self.root, os.path.basename(blend))


def blender_launcher() -> Launcher:
    """Farm tasks start this Blender: ``blender -b LEVEL -c zenith``."""
    return Launcher([bpy.app.binary_path, "-b", BLEND, "-c", "zenith"], blend_after_command=False)


def script_launcher(script: str) -> Launcher:
    """Farm tasks start this Python with the bpy module and bin/zenith (``script``)."""
    return Launcher([sys.executable, os.path.abspath(script)], blend_after_command=True)


def write_job(options: dict, blend: str, out: str, tasks: int, launcher: Launcher) -> str:
    """farm.json, the Open Job Description template and its parameters and the Flamenco job type
    in the job folder ``out``; ``options``: the bake's command-line options that differ from the
    scene's own settings."""
    if not blend:
        raise BakeError("farm-job: the scene has never been saved; farm machines open it from a .blend file")
    if tasks < 1:
        raise BakeError(f"--tasks {tasks}: a job needs at least one direct-light task")
    folder = JobFolder(os.path.abspath(out))
    os.makedirs(folder.root, exist_ok=True)
    options = dict(options)
    options["output"] = os.path.abspath(options["output"]) if options.get("output") else folder.lightmaps
    with open(os.path.join(folder.root, JOB_FILE), "w") as f:
        json.dump({"format": stages.FORMAT, "blend": os.path.abspath(blend), "tasks": tasks,
                   "bake": options}, f, indent=1)
    template = openjd_template(os.path.abspath(blend), tasks, launcher)
    with open(os.path.join(folder.root, TEMPLATE), "w") as f:
        json.dump(template, f, indent=1)
    with open(os.path.join(folder.root, PARAMETERS), "w") as f:
        json.dump({"Level": os.path.abspath(blend), "JobFolder": folder.root}, f, indent=1)
    shutil.copy(FLAMENCO_SCRIPT, os.path.join(folder.root, os.path.basename(FLAMENCO_SCRIPT)))
    return folder.root


def _step(name: str, launcher: Launcher, words: list, depends=(), tasks: int | None = None) -> dict:
    """One OpenJD step running ``words`` (farm-task's) through ``launcher``."""
    command = launcher.command(BLEND, ["farm-task", "--job", "{{Param.JobFolder}}", "--stage", *words])
    step = {"name": name,
            "script": {"actions": {"onRun": {"command": command[0], "args": command[1:]}}}}
    if tasks is not None:
        step["parameterSpace"] = {"taskParameterDefinitions": [
            {"name": "Task", "type": "INT", "range": f"0-{tasks - 1}"}]}
    if depends:
        step["dependencies"] = [{"dependsOn": d} for d in depends]
    return step


def openjd_template(blend: str, tasks: int, launcher: Launcher) -> dict:
    """The job as an Open Job Description template (jobtemplate-2023-09): Prepare, then Direct
    (one task per part, run at once), then Light, then Merge."""
    return {
        "specificationVersion": "jobtemplate-2023-09",
        "name": f"Zenith bake of {os.path.basename(blend)}",
        "parameterDefinitions": [
            # OpenJD allows only defaults inside the template's folder: parameters.json gives both.
            {"name": "Level", "type": "PATH", "objectType": "FILE", "dataFlow": "IN"},
            {"name": "JobFolder", "type": "PATH", "objectType": "DIRECTORY", "dataFlow": "INOUT", "default": "."},
        ],
        "steps": [
            _step("Prepare", launcher, ["prepare"]),
            _step("Direct", launcher, ["direct", "--task", "{{Task.Param.Task}}"], ["Prepare"], tasks),
            _step("Light", launcher, ["light"], ["Direct"]),
            _step("Merge", launcher, ["merge"], ["Light"]),
        ],
    }


def read_job(folder: JobFolder) -> dict:
    path = os.path.join(folder.root, JOB_FILE)
    if not os.path.isfile(path):
        raise BakeError(f"{path}: missing; write the job with `zenith farm-job ... --out {folder.root}`")
    with open(path) as f:
        job = json.load(f)
    if job.get("format") != stages.FORMAT:
        raise BakeError(f"{path}: written by another version of Zenith; write the job again")
    return job


def _printer(phase, fraction):
    print(f"zenith: {phase} {100 * fraction:.0f}%", file=sys.stderr, flush=True)


def run_task(args, make_job, cancelled) -> None:
    """One task of the job in ``args.job``: ``make_job(options)`` builds the open scene's BakeJob
    from the job's stored bake options (a dict)."""
    folder = JobFolder(os.path.abspath(args.job))
    job = read_job(folder)
    options = job["bake"]
    if args.stage == "direct":
        stages.direct_task(folder.work, args.task, job["tasks"], _printer, cancelled)
    elif args.stage == "light":
        stages.light_task(folder.work, job["tasks"], _printer, cancelled)
    elif args.stage == "prepare":
        bake = make_job(options)
        try:
            stages.save_inputs(folder.work, bake.inputs())
        finally:
            bake.rollback()
    else:
        merge(make_job(options), folder, job["blend"])


def merge(bake, folder: JobFolder, blend: str) -> None:
    """The light task's result written as a one-machine bake writes it, the level saved in the job."""
    try:
        inputs = bake.inputs()
        bake.take_result(stages.load_result(folder.work, inputs.digest()))
        bake.finish()
    except BaseException:
        bake.rollback()
        raise
    for warning in bake.warnings:
        print(f"zenith: warning: {warning}", file=sys.stderr)
    bpy.ops.wm.save_as_mainfile(filepath=folder.baked(blend), copy=False)
    print(f"zenith: baked {bake.summary()} into {bake.folder}; saved {folder.baked(blend)}", file=sys.stderr)
