"""The command line: ``blender -b level.blend -c zenith bake [options]``.

The same parser serves bin/zenith, which drives Blender through the bpy module.
Progress goes to stderr; exit 0 on success, non-zero with a one-line reason.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import tempfile
import traceback
import warnings

import bpy

from ..kernels import hdr
from ..kernels import lightmap, progressive
from ..kernels.scene import BakeError
from . import bake as bake_job
from . import farm, gltf, sky_options, sky_settings


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise BakeError(message)


def parser(prog="blender -c zenith", with_file=False) -> argparse.ArgumentParser:
    p = _Parser(prog=prog, description="Zenith lightmap baker")
    sub = p.add_subparsers(dest="command", required=True)
    b = sub.add_parser("bake", help="bake lightmaps for the open scene")
    if with_file:
        b.add_argument("blend", help=".blend file to bake")
        b.add_argument("--save-as", metavar="OUT.blend", help="save the baked scene to this file")
    bake_options(b)
    g = b.add_argument_group("progressive (refine in place, stop early)")
    g.add_argument("--target-error", type=float, metavar="E",
                   help="stop when the bake's own error estimate is at most E (0.02: within 2%% of converged)")
    g.add_argument("--time-budget", type=float, metavar="SECONDS",
                   help="stop before a refinement level that would end past SECONDS from the bake's start")
    b.add_argument("--save", action="store_true", help="save the .blend after baking")
    b.add_argument("--report", metavar="report.json", help="write per-phase seconds, rays, texels, memory")
    b.add_argument("--export", metavar="LEVEL.glb", help="after the bake, export the scene as glTF (see export)")
    _lightmap_encoding(b)
    _farm_parsers(sub, with_file)
    e = sub.add_parser("export", help="export the open scene as glTF with its lightmaps (MOZ_lightmap)")
    if with_file:
        e.add_argument("blend", help=".blend file to export")
    e.add_argument("--out", metavar="LEVEL.glb", required=True, help=".glb (one file) or .gltf (files beside it)")
    _lightmap_encoding(e)
    sky_options.add_sky_parser(sub)
    return p


def bake_options(b) -> None:
    """The options that say what a bake makes: preset, bounces, quality, sky, page size."""
    b.add_argument("--preset", choices=("draft", "preview", "production"))
    b.add_argument("--output", metavar="DIR", help="folder for the lightmap EXR files")
    b.add_argument("--bounces", type=int, default=None,
                   help="diffuse bounces of indirect light (default: the scene's Bounces); 0: direct light only")
    b.add_argument("--bounce-source", choices=("auto", "photons"),
                   help="bounces 2..N: auto (earlier gather passes over the lightmap where every reflecting "
                        "surface is baked, photons otherwise) or photons")
    b.add_argument("--sun-shadows", choices=("rays", "pcf", "vsm", "esm", "esm-log", "evsm2", "evsm4", "auto"),
                   help="sun shadowing: exact rays, a prefiltered shadow map, or auto: the map where it "
                        "costs less than the sun's shadow rays (the draft preset)")
    b.add_argument("--shadow-precision", choices=("fp16", "fp32"), help="shadow-map moment storage")
    b.add_argument("--shadow-map-size", type=int, metavar="N", help="shadow-map texels per side")
    b.add_argument("--cascades", type=int, metavar="N", help="shadow-map cascades around the active camera")
    b.add_argument("--texel-density", type=float, help="texels per metre (overrides the scene)")
    q = b.add_argument_group("quality (override the preset)")
    q.add_argument("--shadow-samples", type=int, metavar="N", help="rays per texel for soft and area lights")
    q.add_argument("--emissive-samples", type=int, metavar="N", help="rays per texel towards emissive meshes")
    q.add_argument("--sky-rays", type=int, metavar="N", help="hemisphere rays per texel for sky light")
    q.add_argument("--photons", type=int, metavar="N", help="photons traced for indirect light")
    q.add_argument("--cut-threshold", type=float, metavar="E", help="illumination cut's relative error")
    q.add_argument("--clusters", type=int, metavar="N", help="final-gather clusters (a count)")
    q.add_argument("--texels-per-cluster", type=int, metavar="N", help="texels per final-gather cluster")
    q.add_argument("--gather-rays", type=int, metavar="N", help="rays per final gather")
    sky_options.add_bake_sky_options(b)
    b.add_argument("--page-size", type=int, help="largest page side in texels (overrides the scene)")


def _farm_parsers(sub, with_file) -> None:
    j = sub.add_parser("farm-job", help="write a render farm job (Open Job Description, Flamenco) that bakes "
                                        "the scene as tasks")
    if with_file:
        j.add_argument("blend", help=".blend file to bake")
    j.add_argument("--out", metavar="JOB", required=True,
                   help="the job's folder on shared storage: its template, work files and lightmaps")
    j.add_argument("--tasks", type=int, default=farm.DEFAULT_TASKS, help="direct-light tasks that can run at once")
    bake_options(j)
    t = sub.add_parser("farm-task", help="run one task of a farm job (the job's template names them)")
    if with_file:
        t.add_argument("blend", help=".blend file the job bakes")
    t.add_argument("--job", metavar="JOB", required=True, help="the job's folder (farm-job --out)")
    t.add_argument("--stage", choices=farm.STAGES, required=True)
    t.add_argument("--task", type=int, default=0, help="the direct stage's task number")


def _lightmap_encoding(p):
    p.add_argument("--lightmap-encoding", choices=hdr.ENCODINGS, default=gltf.DEFAULT_ENCODING,
                   help="lightmap pages in the glTF: hdr (Radiance RGBE, with an sRGB texture for other "
                        "clients), rgbm (RGBM PNG) or srgb (8-bit sRGB PNG scaled by its maximum)")


def run_export(path, encoding):
    for warning in gltf.export_gltf(os.path.abspath(path), encoding):
        print(f"zenith: warning: {warning}", file=sys.stderr)
    print(f"zenith: exported {path}", file=sys.stderr)


def _progress_printer(job):
    last = [None]

    def show(phase, fraction):
        job.phase, job.fraction = phase, fraction
        step = (phase, int(fraction * 10))
        if step != last[0]:
            last[0] = step
            print(f"zenith: {phase} {100 * fraction:.0f}%", file=sys.stderr, flush=True)

    return show


EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}  # 128 + the signal, as shells report it


class _Signals:
    """SIGINT and SIGTERM cancel the bake at its next check instead of killing it mid-write."""

    def __init__(self):
        self.received = None

    def __enter__(self):
        self.saved = {sig: signal.signal(sig, self._note) for sig in EXIT_CODES}
        return self

    def _note(self, signum, frame):
        self.received = signum

    def __exit__(self, *exc):
        for sig, handler in self.saved.items():
            signal.signal(sig, handler)
        return False

    def cancelled(self) -> bool:
        return self.received is not None


def check_file_path(path, option) -> None:
    """One clear line, before any work, for a file the command could not write at the end."""
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise BakeError(f"{option} {path}: the folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise BakeError(f"{option} {path}: the folder {folder} is not writable")


def check_bake_args(args) -> None:
    for option, value in (("--target-error", getattr(args, "target_error", None)),
                          ("--time-budget", getattr(args, "time_budget", None))):
        if value is not None and not (0 < value < float("inf")):
            raise BakeError(f"{option} {value:g}: must be a positive number")
    if args.texel_density is not None and not (0 < args.texel_density < float("inf")):
        raise BakeError(f"--texel-density {args.texel_density:g}: must be a positive number of texels per metre")
    for option, path in (("--report", getattr(args, "report", None)), ("--save-as", getattr(args, "save_as", None))):
        if path:
            check_file_path(path, option)
    if getattr(args, "export", None):
        gltf.check_export_path(args.export)


FARM_JOB_ONLY = ("command", "blend", "out", "tasks")


def bake_namespace(stored: dict) -> argparse.Namespace:
    """The bake options of a farm job: the bake command's defaults, then the job's ``stored``."""
    options = vars(parser().parse_args(["bake"]))
    options.update(stored)
    return argparse.Namespace(**options)


def make_job(args) -> bake_job.BakeJob:
    """The bake the options ``args`` ask for, of the open scene (its Zenith settings set from them)."""
    scene = bpy.context.scene
    props = scene.zenith
    if args.texel_density is not None:
        props.texel_density = args.texel_density
    if args.page_size is not None:
        if not (16 <= args.page_size <= 16384):
            raise BakeError(f"page size {args.page_size} is outside 16..16384 texels")
        props.page_size = args.page_size
    overrides = {
        "sun_shadows": args.sun_shadows, "shadow_precision": args.shadow_precision,
        "bounce_source": args.bounce_source,
        "shadow_map_size": args.shadow_map_size, "cascades": args.cascades,
        **{key: getattr(args, key) for key in ("shadow_samples", "emissive_samples", "sky_rays", "photons",
                                               "cut_threshold", "clusters", "texels_per_cluster",
                                               "gather_rays")},
    }
    preset = args.preset or props.preset
    sky = sky_options.spec_from_args(args, sky_settings.spec_from_scene(scene, preset), table_sizes=preset)
    goal = None
    if getattr(args, "target_error", None) is not None or getattr(args, "time_budget", None) is not None:
        goal = progressive.Goal(args.target_error, args.time_budget)
    job = bake_job.BakeJob(bpy.context, args.preset, args.output, args.bounces, overrides, sky=sky, goal=goal)
    job._progress = _progress_printer(job)
    return job


def run_bake(args, cancelled=lambda: False) -> dict:
    job = make_job(args)
    report = job.run_blocking(cancelled)
    for warning in job.warnings:
        print(f"zenith: warning: {warning}", file=sys.stderr)
    print(f"zenith: baked {job.summary()} into {job.folder}", file=sys.stderr)
    refined = report.get("progressive")
    if refined:
        last = refined["levels"][-1]
        why = {"target": "the target error is met", "budget": "the time budget would be spent",
               "done": "the preset's last level is done"}[refined["stopped"]]
        print(f"zenith: stopped at {last['name']} after {last['seconds']:.1f} s, about "
              f"{100 * last['error_estimate']:.1f}% from converged: {why}", file=sys.stderr)
    if args.report:
        bake_job.write_report(args.report, report)
    return report


def main(argv, prog="blender -c zenith", with_file=False) -> int:
    """Entry point for both launchers; returns the process exit code.  What reaches the
    terminal is progress and one line per warning or error: no Python warning or traceback."""
    with warnings.catch_warnings(), _Signals() as signals:
        warnings.simplefilter("ignore")
        try:
            return _run(argv, prog, with_file, signals)
        except (BakeError, lightmap.Cancelled) as error:
            if signals.cancelled():
                name = signal.Signals(signals.received).name
                print(f"zenith: cancelled by {name}: nothing was written; the scene and earlier lightmaps "
                      f"are as they were", file=sys.stderr)
                return EXIT_CODES[signals.received]
            print(f"zenith: error: {error}", file=sys.stderr)
            return 1
        except RuntimeError as error:  # an operator's ERROR report
            print(f"zenith: error: {str(error).strip().splitlines()[-1]}", file=sys.stderr)
            return 1
        except Exception as error:  # a bug: one line here, the traceback in a file
            path = os.path.join(tempfile.gettempdir(), "zenith-traceback.txt")
            with open(path, "w") as f:
                traceback.print_exc(file=f)
            print(f"zenith: error: internal error ({type(error).__name__}: {error}); details in {path}",
                  file=sys.stderr)
            return 1


def _run(argv, prog, with_file, signals) -> int:
    args = parser(prog, with_file).parse_args(argv)
    if args.command == "sky":
        return sky_options.run_sky(args)
    if args.command in ("bake", "farm-job"):
        check_bake_args(args)
    if with_file:
        if not os.path.isfile(args.blend):
            raise BakeError(f"{args.blend}: no such .blend file")
        bpy.ops.wm.open_mainfile(filepath=os.path.abspath(args.blend), load_ui=False)
    if args.command == "export":
        run_export(args.out, args.lightmap_encoding)
        return 0
    if args.command == "farm-job":
        options = {key: value for key, value in vars(args).items() if key not in FARM_JOB_ONLY}
        folder = farm.write_job(options, bpy.data.filepath, args.out, args.tasks,
                                farm.script_launcher(sys.argv[0]) if with_file else farm.blender_launcher())
        print(f"zenith: wrote the farm job {folder}", file=sys.stderr)
        return 0
    if args.command == "farm-task":
        farm.run_task(args, lambda stored: make_job(bake_namespace(stored)), signals.cancelled)
        return 0
    if args.save and not getattr(args, "save_as", None) and not bpy.data.filepath:
        raise BakeError("--save: the scene has never been saved; use --save-as")
    run_bake(args, signals.cancelled)
    if getattr(args, "save_as", None):
        bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath(args.save_as), copy=False)
    elif args.save:
        bpy.ops.wm.save_mainfile()
    if args.export:
        run_export(args.export, args.lightmap_encoding)
    return 0


def register():
    if hasattr(bpy.utils, "register_cli_command"):
        register.handle = bpy.utils.register_cli_command("zenith", main)


def unregister():
    handle = getattr(register, "handle", None)
    if handle is not None:
        bpy.utils.unregister_cli_command(handle)
        register.handle = None
