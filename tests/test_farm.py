"""A bake split over a render farm: the Open Job Description job run by openjd-cli (tasks of one
step at once, as farm workers run them), the Flamenco job type compiled by Node, and the stages'
files (re-run after a kill, refused when missing or damaged)."""

import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time

import bpy
import numpy as np
import pytest

from scenes import add_light, small_room
from test_workflow import ROOT, run_cli

TASKS = 3
# 24 texels/m: about 43,000 texels, enough chunks of the direct pass for three tasks.
BAKE = ["--preset", "draft", "--bounces", "2", "--texel-density", "24"]
OPENJD = os.path.join(os.path.dirname(sys.executable), "openjd")


def openjd(job, step, *extra):
    return subprocess.Popen([OPENJD, "run", str(job / "zenith.template.json"), "-p",
                             f"file://{job / 'parameters.json'}", "--step", step, "--no-run-dependencies", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def finished(process):
    out, _ = process.communicate(timeout=600)
    assert process.returncode == 0 and "Session ended successfully" in out, out[-3000:]
    return out


def page(path):
    from bl_ext.user_default.zenith.addon import exr

    return exr.read_exr(str(path))


@pytest.fixture
def level(zenith, empty_scene, tmp_path):
    """The small room lit by a point and a sun, saved, and its one-machine bake."""
    small_room()
    add_light("POINT")
    add_light("SUN")
    blend = tmp_path / "level.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    one = run_cli("bake", str(blend), *BAKE, "--output", str(tmp_path / "one"), cwd=tmp_path)
    assert one.returncode == 0, one.stderr
    job = tmp_path / "job"
    written = run_cli("farm-job", str(blend), "--out", str(job), "--tasks", str(TASKS), *BAKE, cwd=tmp_path)
    assert written.returncode == 0, written.stderr
    return blend, job, page(tmp_path / "one" / "Scene_lightmap.1001.exr")


def test_the_farm_job_run_by_openjd_gives_the_one_machine_bake_bit_for_bit(level):
    """openjd-cli validates the template and runs its steps in order, the Direct step's tasks
    at once in three sessions: the merged page is the one-machine bake's bit for bit, and the
    level saved in the job shows it through its materials."""
    blend, job, one = level
    check = subprocess.run([OPENJD, "check", str(job / "zenith.template.json")], capture_output=True, text=True)
    assert check.returncode == 0, check.stdout + check.stderr
    template = json.loads((job / "zenith.template.json").read_text())
    assert template["specificationVersion"] == "jobtemplate-2023-09"
    assert [s["name"] for s in template["steps"]] == ["Prepare", "Direct", "Light", "Merge"]
    finished(openjd(job, "Prepare"))
    started = time.perf_counter()
    directs = [openjd(job, "Direct", "-tp", f"Task={k}") for k in range(TASKS)]
    for process in directs:
        finished(process)
    print(f"{TASKS} direct tasks at once: {time.perf_counter() - started:.1f} s")
    parts = [pickle.loads((job / "work" / f"direct.{k}.pkl").read_bytes()) for k in range(TASKS)]
    assert all(p["rays"] > 0 for p in parts)  # each task traced its own part
    lit = [p["light"].max(axis=1) > 0 for p in parts]
    assert not np.any(np.sum(lit, axis=0) > 1)  # and no texel twice
    finished(openjd(job, "Light"))
    finished(openjd(job, "Merge"))
    farm = page(job / "lightmaps" / "Scene_lightmap.1001.exr")
    assert farm.shape == one.shape and np.array_equal(farm, one)
    bpy.ops.wm.open_mainfile(filepath=str(job / "level.blend"))
    images = [i for i in bpy.data.images if i.filepath and "Scene_lightmap" in i.filepath]
    assert images and os.path.samefile(bpy.path.abspath(images[0].filepath).replace("<UDIM>", "1001"),
                                       job / "lightmaps" / "Scene_lightmap.1001.exr")


def task(job, blend, *words):
    return [sys.executable, os.path.join(ROOT, "bin", "zenith"), "farm-task", str(blend), "--job", str(job), *words]


def run_task(job, blend, *words):
    return subprocess.run(task(job, blend, *words), capture_output=True, text=True, timeout=600)


def test_a_killed_task_run_again_repeats_its_own_work_and_a_missing_file_is_named(level):
    """Direct task 1 killed while it runs and then run again writes what an uninterrupted run
    writes, and the job's result is still the one-machine bake's.  A stage file that is missing
    or damaged stops the task that reads it with one line naming it."""
    blend, job, one = level
    work = job / "work"
    assert run_task(job, blend, "--stage", "prepare").returncode == 0
    for k in range(TASKS):
        assert run_task(job, blend, "--stage", "direct", "--task", str(k)).returncode == 0
    clean = pickle.loads((work / "direct.1.pkl").read_bytes())
    (work / "direct.1.pkl").unlink()
    killed = subprocess.Popen(task(job, blend, "--stage", "direct", "--task", "1"), stderr=subprocess.PIPE, text=True)
    for line in killed.stderr:
        if line.startswith("zenith: direct") or line.startswith("zenith: texels"):
            killed.send_signal(signal.SIGKILL)
            break
    killed.wait(timeout=60)
    assert killed.returncode == -signal.SIGKILL
    assert not (work / "direct.1.pkl").exists()  # nothing half-written under the stage's name
    assert run_task(job, blend, "--stage", "direct", "--task", "1").returncode == 0
    again = pickle.loads((work / "direct.1.pkl").read_bytes())  # the same light and rays (not seconds)
    assert np.array_equal(again["light"], clean["light"]) and again["rays"] == clean["rays"] > 0

    shutil.move(work / "direct.2.pkl", job / "aside.pkl")
    missing = run_task(job, blend, "--stage", "light")
    assert missing.returncode == 1
    assert missing.stderr.strip().splitlines()[-1] == (f"zenith: error: {work / 'direct.2.pkl'}: missing; run the "
                                                        f"task that writes 'direct.2' again")
    damaged = bytearray((job / "aside.pkl").read_bytes())
    damaged[len(damaged) // 2] ^= 0xFF
    (work / "direct.2.pkl").write_bytes(bytes(damaged))
    broken = run_task(job, blend, "--stage", "light")
    assert broken.returncode == 1 and "direct.2.pkl: damaged" in broken.stderr.strip().splitlines()[-1]
    shutil.move(job / "aside.pkl", work / "direct.2.pkl")
    assert run_task(job, blend, "--stage", "light").returncode == 0
    assert run_task(job, blend, "--stage", "merge").returncode == 0
    assert np.array_equal(page(job / "lightmaps" / "Scene_lightmap.1001.exr"), one)


HARNESS = """
const fs = require("fs");
const tasks = [];
globalThis.author = {
  Task: (name, type) => { const t = { name, type, commands: [], deps: [],
    addCommand(c) { this.commands.push(c); }, addDependency(d) { this.deps.push(d.name); } }; return t; },
  Command: (name, parameters) => ({ name, parameters }),
};
eval(fs.readFileSync(process.argv[2], "utf8") + "\\nglobalThis.compileJob = compileJob; globalThis.JOB_TYPE = JOB_TYPE;");
const job = { settings: JSON.parse(process.argv[3]), addTask(t) { tasks.push(t); } };
compileJob(job);
console.log(JSON.stringify({ label: JOB_TYPE.label, tasks: tasks.map((t) => ({ name: t.name, deps: t.deps,
  command: t.commands[0].name, blendfile: t.commands[0].parameters.blendfile, args: t.commands[0].parameters.args })) }));
"""


def test_the_flamenco_job_type_compiles_to_the_same_graph_of_zenith_commands(zenith, tmp_path):
    """Node runs the Flamenco job type's compileJob with Flamenco's author API stood in: it writes
    the job, then Prepare, Direct 0..N-1 (each after Prepare), Light (after every Direct) and
    Merge, each a blender-render command whose words after `-c zenith` are a valid Zenith
    command line, the same stages the OpenJD template runs."""
    from bl_ext.user_default.zenith.addon import cli, farm

    harness = tmp_path / "harness.js"
    harness.write_text(HARNESS)
    settings = {"blendfile": "/farm/level.blend", "job_folder": "/farm/job", "tasks": 3,
                "bake_options": "--preset production  --bounces 2"}
    out = subprocess.run(["node", str(harness), farm.FLAMENCO_SCRIPT, json.dumps(settings)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    graph = json.loads(out.stdout)
    names = [t["name"] for t in graph["tasks"]]
    assert names == ["Write job", "Prepare", "Light", "Direct 0", "Direct 1", "Direct 2", "Merge"]
    deps = {t["name"]: t["deps"] for t in graph["tasks"]}
    assert deps["Prepare"] == ["Write job"] and deps["Merge"] == ["Light"]
    assert deps["Light"] == ["Direct 0", "Direct 1", "Direct 2"]
    assert all(deps[f"Direct {k}"] == ["Prepare"] for k in range(3))
    parser = cli.parser()
    stages = []
    for t in graph["tasks"]:
        assert t["command"] == "blender-render" and t["blendfile"] == "/farm/level.blend"
        assert t["args"][:2] == ["-c", "zenith"]
        args = parser.parse_args(t["args"][2:])
        if args.command == "farm-job":
            assert args.out == "/farm/job" and args.tasks == 3 and args.preset == "production" and args.bounces == 2
        else:
            assert args.job == "/farm/job"
            stages.append(args.stage)
    assert sorted(set(stages)) == sorted(farm.STAGES)


def test_write_farm_job_in_the_ui_writes_a_job_of_blender_commands_for_the_saved_level(zenith, empty_scene, tmp_path):
    """The Render panel's Write Farm Job refuses an unsaved or changed level (the farm opens the
    saved file) and otherwise writes the job: its OpenJD steps run Blender on the level with
    `-c zenith farm-task`, words the command line parses."""
    from bl_ext.user_default.zenith.addon import cli

    small_room()
    add_light("POINT")
    with pytest.raises(RuntimeError, match="save the level first"):
        bpy.ops.zenith.farm_job(directory=str(tmp_path / "job"), tasks=2)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "level.blend"))
    assert bpy.ops.zenith.farm_job(directory=str(tmp_path / "job"), tasks=2) == {"FINISHED"}
    job = json.loads((tmp_path / "job" / "farm.json").read_text())
    assert job["tasks"] == 2 and job["blend"] == str(tmp_path / "level.blend")
    template = json.loads((tmp_path / "job" / "zenith.template.json").read_text())
    for step in template["steps"]:
        run = step["script"]["actions"]["onRun"]
        assert run["args"][:4] == ["-b", "{{Param.Level}}", "-c", "zenith"]
        words = [w.replace("{{Param.JobFolder}}", "job").replace("{{Task.Param.Task}}", "1") for w in run["args"][4:]]
        assert cli.parser().parse_args(words).command == "farm-task"
    assert template["steps"][1]["parameterSpace"]["taskParameterDefinitions"][0]["range"] == "0-1"
