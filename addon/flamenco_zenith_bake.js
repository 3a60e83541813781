// SPDX-License-Identifier: GPL-3.0-or-later
// Zenith's lightmap bake as a Flamenco job type: copy this file into the Flamenco Manager's
// scripts/ folder (beside flamenco-manager) and restart the Manager.  The job writes the farm
// job (zenith farm-job), then runs its tasks: Prepare, Direct 0..N-1 (at once), Light, Merge,
// each an ordinary `blender -b level.blend -c zenith farm-task ...` command.

const JOB_TYPE = {
  label: "Zenith Lightmap Bake",
  description: "Bake Zenith lightmaps as tasks over the farm; the baked level and its pages land in the job folder",
  settings: [
    { key: "blendfile", type: "string", required: true, visible: "web",
      description: "The level to bake (the submitted .blend)" },
    { key: "job_folder", type: "string", subtype: "dir_path", required: true, visible: "submission",
      description: "Shared folder for the job's work files, lightmap pages and the baked level" },
    { key: "tasks", type: "int32", default: 4, propargs: { min: 1, max: 256 }, visible: "submission",
      description: "Direct-light tasks that can run at once" },
    { key: "bake_options", type: "string", default: "--preset preview", visible: "submission",
      description: "Zenith bake options, as on the command line (for example --preset production --bounces 2)" },
  ],
};

function zenithTask(job, name, words) {
  const task = author.Task(name, "blender");
  task.addCommand(author.Command("blender-render", {
    exe: "{blender}",
    exeArgs: "{blenderArgs}",
    argsBefore: [],
    blendfile: job.settings.blendfile,
    args: ["-c", "zenith"].concat(words),
  }));
  job.addTask(task);
  return task;
}

function compileJob(job) {
  const settings = job.settings;
  const folder = settings.job_folder;
  const options = (settings.bake_options || "").split(/\s+/).filter((word) => word.length > 0);
  const write = zenithTask(job, "Write job", ["farm-job", "--out", folder, "--tasks", String(settings.tasks)]
    .concat(options));
  const stage = (name, words) => zenithTask(job, name, ["farm-task", "--job", folder, "--stage"].concat(words));
  const prepare = stage("Prepare", ["prepare"]);
  prepare.addDependency(write);
  const light = stage("Light", ["light"]);
  for (let k = 0; k < settings.tasks; k++) {
    const direct = stage(`Direct ${k}`, ["direct", "--task", String(k)]);
    direct.addDependency(prepare);
    light.addDependency(direct);
  }
  const merge = stage("Merge", ["merge"]);
  merge.addDependency(light);
}
