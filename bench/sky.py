"""Sky light: atmosphere tables, SH order and the per-frame time-of-day relight, measured side by side.

    .venv/bin/python bench/sky.py [--sections tables,sh,relight] [--bands 8] [--frames 200]
                                  [--materials 1,16,64]

1. Atmosphere tables (kernels/atmosphere.py), Earth, 4 orders, for each TABLE_PRESETS size:
   seconds of a cold precompute (no disk cache), table bytes (float64 in memory; the disk cache
   stores float32), and the error against a finer reference table set (REFERENCE below, made
   once and cached in bench/cache/ with the seconds it took): sky radiance seen from the ground
   over view directions from -10 to 90 deg elevation, all azimuths, suns at SUN_ELEVATIONS;
   ground sky irradiance (the irradiance table) for suns from -10 to 90 deg; transmittance to
   the top from 0-50 km against a brute-force optical-depth integral (exact, not the reference);
   and the identity "table irradiance = integral of sky_radiance cos over the hemisphere".
   Suns sit on the reference's own mu_s nodes (SUN_ELEVATIONS snapped to the nearest; the
   irradiance at every node from -10 to 90 deg), so its interpolation in mu_s, which is what
   the smaller tables are judged on in twilight, adds nothing to its own error.
   The reference's own error: a second table, on 'preview' sizes, measures the scattering
   density's direction rule from 16 x 32 to 64 x 128 nodes (split at the horizon, where the
   incident light jumps from sky to ground): within 0.1% with the sun high and ~0.5% in
   twilight at 16 x 32, so the reference's 24 x 48 rule resolves errors down to about that.
2. SH order (kernels/skylight.py), CIE type 12 (clear) and the atmosphere, 'preview' tables,
   bands 1..--bands: projection seconds (project_sky_sh), fit seconds (sky_fit_table, holdout
   included), the SkyFit's own fit/holdout/level errors, one relight (SkyFit.for_spec) in
   microseconds, and the error of the irradiance E(n) of 256 normals from the SH (through the
   fit, and by direct projection) against a direct numerical integral of the sky radiance.
3. Relight per frame in Blender: a PRT bake of --materials planes (one material each), the
   Time of Day animated, scene.frame_set over --frames frames with the add-on's frame handler
   (addon/sky_relight.update_sky_time writes the scene properties the "Zenith Sky PRT" group reads)
   against the same frames
   with the handler removed; and update_sky_time called directly.

   Headless: no viewport draws, so what a GPU spends on the changed uniforms is not in it.

Prints tables, writes bench/results/sky.json (sections not rerun are kept from the last file)
and docs/sky_bench.png (matplotlib, bench/requirements.txt). Zenith is registered from this
source tree (demo/level.py's load_zenith). About 14 minutes on 2 cores the first time (the reference
tables take 8 of them), 6 minutes once they are cached (the direction-rule table 3 of them).
"""

import argparse
import json
import os
import platform
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "demo"))
sys.path.insert(0, os.path.join(ROOT, "tests"))

from kernels import atmosphere as atm  # noqa: E402
from kernels import sh  # noqa: E402
from kernels.solar import sun_direction  # noqa: E402
from geometry import upper_hemisphere  # noqa: E402  (tests/geometry.py, bpy-free)

SUN_ELEVATIONS = (90.0, 45.0, 10.0, 2.0, -4.0)
SUN_AZIMUTH = 120.0  # the SH section turns the sky: rotate_z is part of every relight
# Production with twice the transmittance, mu and mu_s nodes and a finer direction rule. r and
# nu stay: a ground viewer sits on r node 0, and nu only carries the smooth multiple orders.
REFERENCE = atm.TableSizes(128, 512, 32, 256, 64, 8, 24, 48, 64, 256)
CACHE = os.path.join(ROOT, "bench", "cache")


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{cpu}, {os.cpu_count()} cores, numpy {np.__version__}, Python {platform.python_version()}"


def table_bytes(tables) -> int:
    """Bytes of the lookup tables as float64 (in memory after a precompute; a cache load is float32)."""
    return 8 * sum(a.size for a in (tables.optical_depth, tables.rayleigh_single, tables.mie_single,
                                    tables.multiple, tables.irradiance))


def reference_tables():
    """REFERENCE tables from bench/cache, or computed (cold) and cached; (tables, seconds)."""
    params = atm.PRESETS["earth"]
    path = atm.cache_path(CACHE, params, REFERENCE)
    sidecar = path[:-4] + ".json"
    if os.path.exists(path) and os.path.exists(sidecar):
        with open(sidecar) as f:
            return atm.AtmosphereTables.load(path, params, REFERENCE), json.load(f)["seconds"]
    print("computing the reference tables (once; cached in bench/cache/) ...", flush=True)
    t = time.perf_counter()
    tables = atm.precompute(params, REFERENCE)
    seconds = time.perf_counter() - t
    os.makedirs(CACHE, exist_ok=True)
    tables.save(path)
    with open(sidecar, "w") as f:
        json.dump({"seconds": seconds, "machine": machine()}, f)
    return tables, seconds


def view_directions():
    el = np.array([-10, -5, -2, -0.5, 0.5, 1, 2, 3, 5, 7, 10, 15, 20, 30, 45, 60, 75, 89.9])
    az = np.arange(0.0, 360.0, 10.0)
    e, a = np.meshgrid(el, az, indexing="ij")
    return sun_direction(e.ravel(), a.ravel())


def relative_errors(a, b, floor=1e-3):
    """(RMSE / mean, max |a - b| / b over values above floor x max b)."""
    rmse = float(np.sqrt(np.mean((a - b) ** 2)) / np.mean(np.abs(b)))
    keep = b > floor * b.max()
    return rmse, float(np.max(np.abs(a[keep] - b[keep]) / b[keep]))


def exact_transmittance(p, r, mu, n=2048):
    """exp(-integral of extinction) to the top along (r, mu), Gauss-Legendre, (K, 3)."""
    length = atm.distance_to_top(r, mu, p.top_radius)
    t, w = np.polynomial.legendre.leggauss(n)
    d = length[:, None] * 0.5 * (t + 1)
    rr = np.sqrt(d * d + 2 * r[:, None] * mu[:, None] * d + r[:, None] ** 2)
    tau = np.einsum("kj,kjc->kc", 0.5 * length[:, None] * w, atm._extinction(p, rr - p.bottom_radius))
    return np.exp(-tau)


def identity(tables, elevations):
    """Per sun elevation: max over channels of |table irradiance / integral of sky_radiance cos - 1|."""
    dirs, w, mu = upper_hemisphere()
    out = []
    for el in elevations:
        sun = sun_direction(el, 0.0)
        integral = np.sum(atm.sky_radiance(tables, 0.0, dirs, sun) * (w * mu)[:, None], axis=0)
        out.append(float(np.max(np.abs(atm.sky_irradiance(tables, 0.0, sun)[0] / integral - 1))))
    return out


def bench_tables():
    print(f"\n== Atmosphere tables (Earth, 4 orders); machine: {machine()}", flush=True)
    ref, ref_seconds = reference_tables()
    p = atm.PRESETS["earth"]
    dirs = view_directions()
    nodes = np.degrees(np.arcsin(ref.mapping.mu_s_of_x(np.linspace(0.0, 1.0, REFERENCE.scattering_mu_s))))
    irr_el = nodes[nodes >= -10.0]
    irr_suns = sun_direction(irr_el, 0.0)
    # sun elevation as evaluated (a reference node) for each nominal one (the JSON keys)
    sky_el = {el: float(nodes[np.argmin(np.abs(nodes - el))]) for el in SUN_ELEVATIONS}
    rb = p.bottom_radius
    rays_r, rays_mu = [], []
    for h in (0.0, 1e3, 5e3, 20e3, 50e3):
        r = rb + h
        mu_h = -np.sqrt(max(1 - (rb / r) ** 2, 0.0)) + 1e-6
        s = np.linspace(0.0, 1.0, 48)
        rays_r.append(np.full(48, r))
        rays_mu.append(mu_h + (1 - mu_h) * s * s)
    rays_r, rays_mu = np.concatenate(rays_r), np.concatenate(rays_mu)
    t_exact = exact_transmittance(p, rays_r, rays_mu)
    ref_sky = {el: atm.sky_radiance(ref, 0.0, dirs, sun_direction(sky_el[el], 0.0)) for el in SUN_ELEVATIONS}
    ref_irr = atm.sky_irradiance(ref, 0.0, irr_suns)
    rows = []
    candidates = [(name, atm.TABLE_PRESETS[name]) for name in ("draft", "preview", "production")]
    for name, sizes in candidates + [("reference", REFERENCE)]:
        if name == "reference":
            tables, seconds = ref, ref_seconds
        else:
            t = time.perf_counter()
            tables = atm.precompute(p, sizes)  # cold: no cache_dir
            seconds = time.perf_counter() - t
        row = dict(size=name, sizes={k: getattr(sizes, k) for k in atm.TableSizes.__dataclass_fields__},
                   seconds=seconds, table_bytes=table_bytes(tables))
        if name != "reference":
            sky = {el: relative_errors(atm.sky_radiance(tables, 0.0, dirs, sun_direction(sky_el[el], 0.0)), ref_sky[el])
                   for el in SUN_ELEVATIONS}
            row["sun_elevations_evaluated"] = {str(el): v for el, v in sky_el.items()}
            row["sky_rel_rmse"] = {str(el): v[0] for el, v in sky.items()}
            row["sky_rel_max"] = {str(el): v[1] for el, v in sky.items()}
            rel = atm.sky_irradiance(tables, 0.0, irr_suns) / ref_irr - 1
            for part, keep in (("day", irr_el >= 0.0), ("twilight", irr_el < 0.0)):
                row[f"irradiance_{part}_rel_rms"] = float(np.sqrt(np.mean(rel[keep] ** 2)))
                row[f"irradiance_{part}_rel_max"] = float(np.max(np.abs(rel[keep])))
        t_tab = tables.transmittance_to_top(rays_r, rays_mu)
        keep = t_exact > 1e-3
        rel_t = t_tab[keep] / t_exact[keep] - 1
        row["transmittance_rel_rms"] = float(np.sqrt(np.mean(rel_t ** 2)))
        row["transmittance_rel_max"] = float(np.max(np.abs(rel_t)))
        row["identity"] = dict(zip(map(str, SUN_ELEVATIONS), identity(tables, SUN_ELEVATIONS)))
        nodes = np.degrees(np.arcsin(tables.mapping.mu_s_of_x(np.linspace(0, 1, tables.irradiance.shape[1]))))
        row["identity_max_at_nodes"] = max(identity(tables, nodes[nodes > -10.0]))
        rows.append(row)
        print(f"{name}: {seconds:.1f} s, {row['table_bytes'] / 2**20:.1f} MiB", flush=True)

    print("\nsky radiance from the ground against the reference, relative RMSE (max) per sun elevation (evaluated at "
          + ", ".join(f"{v:.2f}" for v in sky_el.values()) + " deg, the reference's nodes)")
    print("size        seconds  MiB(f64) " + "".join(f"{f'sun {e:g}':>17s}" for e in SUN_ELEVATIONS))
    for row in rows:
        cells = "".join(f"{row['sky_rel_rmse'][str(e)]:9.4f} ({row['sky_rel_max'][str(e)]:.3f})" if "sky_rel_rmse"
                        in row else f"{'-':>17s}" for e in SUN_ELEVATIONS)
        print(f"{row['size']:10s} {row['seconds']:8.1f} {row['table_bytes'] / 2**20:8.1f}  {cells}")
    print("\nground sky irradiance against the reference at its mu_s nodes (day: sun 0..90, twilight: -10..0 deg), "
          "relative RMS / max;"
          "\ntransmittance against the exact integral, relative RMS / max; |E table / integral of L cos - 1| at sun "
          "90, 45 and the worst mu_s node")
    print("size        E day rms   max      E twilight rms  max     T rms    T max     E=intL 90  45      nodes")
    for row in rows:
        e = (f"{row['irradiance_day_rel_rms']:9.4f} {row['irradiance_day_rel_max']:7.4f}   "
             f"{row['irradiance_twilight_rel_rms']:9.4f} {row['irradiance_twilight_rel_max']:8.4f}"
             if "irradiance_day_rel_rms" in row else f"{'-':>9s} {'-':>7s}   {'-':>9s} {'-':>8s}")
        ident = row["identity"]
        print(f"{row['size']:10s} {e}    {row['transmittance_rel_rms']:.1e}  {row['transmittance_rel_max']:.1e}   "
              f"{ident['90.0']:.4f}  {ident['45.0']:.4f}  {row['identity_max_at_nodes']:.4f}")
    return rows


def bench_direction_rule():
    """The scattering density's direction rule on 'preview' table sizes, against the finest rule
    here (64 x 128). The rule is split at the horizon, where the incident light jumps from sky to
    ground (a sun-centred rule, used before, cut it through its sparse outer rings with the sun
    high and was 4.1% off at 16 x 32 with the sun overhead, 0.9% at 48 x 96)."""
    import dataclasses

    print("\n== Scattering-density direction rule ('preview' sizes), sky radiance rel RMSE against 64 x 128 nodes",
          flush=True)
    dirs = view_directions()
    base = atm.TABLE_PRESETS["preview"]
    results = {}
    for n in (16, 24, 32, 48, 64):
        t = time.perf_counter()
        tables = atm.precompute("earth", dataclasses.replace(base, direction_theta=n, direction_phi=2 * n))
        results[n] = (time.perf_counter() - t, [atm.sky_radiance(tables, 0.0, dirs, sun_direction(el, 0.0))
                                                for el in SUN_ELEVATIONS])
    rows = []
    print("rule       seconds " + "".join(f"{f'sun {e:g}':>10s}" for e in SUN_ELEVATIONS))
    for n, (seconds, sky) in results.items():
        errors = [relative_errors(a, b)[0] for a, b in zip(sky, results[64][1])]
        rows.append(dict(direction_theta=n, direction_phi=2 * n, seconds=seconds,
                         sky_rel_rmse=dict(zip(map(str, SUN_ELEVATIONS), errors))))
        print(f"{n:3d} x {2 * n:3d} {seconds:8.1f} " + "".join(f"{e:10.4f}" for e in errors))
    return rows


def fibonacci_normals(n=256):
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = np.pi * (3 - np.sqrt(5)) * k
    s = np.sqrt(1 - z * z)
    return np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=-1)


def sphere_split_rule(n_up=192, n_down=64):
    """The sphere as two Gauss-Legendre hemispheres (the CIE sky jumps to 0 at the horizon)."""
    up, w_up, _ = upper_hemisphere(n_up, 2 * n_up)
    down, w_down, _ = upper_hemisphere(n_down, 2 * n_down)
    down = down * np.array([1, 1, -1])
    return np.concatenate([up, down]), np.concatenate([w_up, w_down])


def best_of(fn, repeat=3):
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def bench_sh(max_bands):
    from kernels import skylight

    print("\n== SH order against error and time (sky of 'preview' tables; E of 256 normals against a "
          "direct integral)", flush=True)
    dirs, weights = sphere_split_rule()
    normals = fibonacci_normals()
    cosines = np.maximum(normals @ dirs.T, 0.0) * weights[None, :]  # (normals, dirs)
    rows = []
    for kind in ("cie", "atmosphere"):
        base = skylight.SkySpec(kind=kind, cie_type=12, table_sizes="preview", sun_azimuth_deg=SUN_AZIMUTH)
        skylight.atmosphere_tables(base)  # tables once, outside every timing
        truth = {}
        for el in SUN_ELEVATIONS:
            spec = base.with_sun(el, SUN_AZIMUTH)
            truth[el] = cosines @ skylight.sky_radiance(spec, dirs)
        for bands in range(1, max_bands + 1):
            spec45 = base.with_sun(45.0, SUN_AZIMUTH)
            projection_s = best_of(lambda: skylight.project_sky_sh(spec45, bands))
            t = time.perf_counter()
            fit = skylight.sky_fit_table(base, bands)
            fit_s = time.perf_counter() - t
            count = 2000
            t = time.perf_counter()
            for _ in range(count):
                fit.for_spec(spec45)
            relight_us = (time.perf_counter() - t) / count * 1e6
            err = {"fit": {}, "projection": {}}
            for el in SUN_ELEVATIONS:
                spec = base.with_sun(el, SUN_AZIMUTH)
                b = truth[el]
                for how, coeffs in (("fit", fit.for_spec(spec)), ("projection", skylight.project_sky_sh(spec, bands))):
                    a = sh.irradiance(coeffs, normals)
                    err[how][str(el)] = dict(rel_rmse=float(np.sqrt(np.mean((a - b) ** 2)) / np.mean(b)),
                                             max_over_max=float(np.max(np.abs(a - b)) / np.max(b)))
            row = dict(sky=kind, bands=bands, projection_seconds=projection_s, fit_seconds=fit_s,
                       relight_microseconds=relight_us, fit_error=fit.fit_error, holdout_error=fit.holdout_error,
                       level_error=fit.level_error, degree=fit.degree, irradiance_error=err)
            rows.append(row)
    print("\nsky         L  project ms  fit s  relight us  fit err  holdout  level err   E rel RMSE, worst day sun"
          " (fit / projected)   sun -4 (fit / projected)")
    for row in rows:
        day = [str(e) for e in SUN_ELEVATIONS if e >= 0.0]
        worst = {how: max(row["irradiance_error"][how][e]["rel_rmse"] for e in day) for how in ("fit", "projection")}
        night = {how: row["irradiance_error"][how]["-4.0"]["rel_rmse"] for how in ("fit", "projection")}
        print(f"{row['sky']:10s} {row['bands']:2d}  {row['projection_seconds'] * 1e3:9.1f}  {row['fit_seconds']:5.2f}  "
              f"{row['relight_microseconds']:9.1f}  {row['fit_error']:.1e}  {row['holdout_error']:.1e}  "
              f"{row['level_error']:.1e}    {worst['fit']:.4f} / {worst['projection']:.4f}"
              f"                      {night['fit']:.4f} / {night['projection']:.4f}")
    print("\nE rel RMSE per sun elevation (through the fit):")
    print("sky         L  " + "  ".join(f"{e:>7g}" for e in SUN_ELEVATIONS) + "    max|dE|/maxE (worst)")
    for row in rows:
        e = row["irradiance_error"]["fit"]
        cells = "  ".join(f"{e[str(x)]['rel_rmse']:7.4f}" for x in SUN_ELEVATIONS)
        print(f"{row['sky']:10s} {row['bands']:2d}  {cells}    {max(v['max_over_max'] for v in e.values()):.4f}")
    return rows


def bench_relight(material_counts, frames):
    import bpy

    import level

    level.load_zenith()
    from scenes import diffuse_material, plane
    from zenith.addon import sky_prt, sky_relight
    from zenith.addon.bake import BakeJob
    from zenith.kernels import skylight

    print(f"\n== Time-of-day relight per frame in Blender {bpy.app.version_string} (headless, "
          f"{frames} frames)", flush=True)
    out = os.path.join(ROOT, "bench", "out", "sky")
    os.makedirs(out, exist_ok=True)
    rows = []
    for count in material_counts:
        bpy.ops.wm.read_homefile(use_empty=True)
        side = int(np.ceil(np.sqrt(count)))
        for k in range(count):
            plane(f"Tile {k}", (0.9, 0.9), ((k % side) - side / 2, (k // side) - side / 2, 0.0),
                  material=diffuse_material(f"M{k}", (0.2 + 0.6 * (k % 3) / 2, 0.5, 0.5)))
        scene = bpy.context.scene
        scene.zenith.texel_density = 4.0
        spec = skylight.SkySpec.from_time(48.85, 2.35, "2024-06-21 09:00", 2.0, kind="cie", cie_type=12,
                                          table_sizes="draft", prt=True)
        t = time.perf_counter()
        BakeJob(bpy.context, "draft", out, bounces=0, sky=spec).run_blocking()
        bake_s = time.perf_counter() - t
        assert bpy.data.node_groups.get(sky_prt.GROUP_NAME) is not None, "the PRT bake made no node group"
        users = sum(1 for m in bpy.data.materials if m.node_tree and sky_prt.GROUP_NODE in m.node_tree.nodes)
        scene.zenith.time_of_day = 6.0
        scene.keyframe_insert("zenith.time_of_day", frame=1)
        scene.zenith.time_of_day = 20.0
        scene.keyframe_insert("zenith.time_of_day", frame=frames)
        scene.frame_set(1)
        scene.frame_set(2)  # the fit is made (or read from the scene) once, before timing

        def run_frames():
            t = time.perf_counter()
            for f in range(1, frames + 1):
                scene.frame_set(f)
            return (time.perf_counter() - t) / frames * 1e3

        sky_relight.register_time_handler()
        with_sky = min(run_frames() for _ in range(2))
        first = sky_prt.group_coefficients().copy()
        scene.frame_set(frames // 2)
        moved = float(np.abs(sky_prt.group_coefficients() - first).max())
        sky_relight.unregister_time_handler()
        without = min(run_frames() for _ in range(2))
        sky_relight.register_time_handler()
        n = 200
        t = time.perf_counter()
        for k in range(n):
            sky_relight.update_sky_time(scene)
        direct_ms = (time.perf_counter() - t) / n * 1e3
        row = dict(blender=bpy.app.version_string, materials=count, group_users=users, bake_seconds=bake_s, frames=frames,
                   frame_ms_with_sky=with_sky, frame_ms_without_sky=without, sky_ms_per_frame=with_sky - without,
                   update_sky_time_ms=direct_ms, coefficients_changed=moved > 0)
        rows.append(row)
        print(f"{count:4d} materials ({users} with the group): frame_set {with_sky:6.3f} ms with the sky handler, "
              f"{without:6.3f} ms without -> sky {with_sky - without:6.3f} ms/frame; update_sky_time "
              f"{direct_ms:6.3f} ms", flush=True)
    return rows


def plot(result, path):
    """Left: sky radiance error against precompute seconds per table size. Right: irradiance
    error against SH bands (through the fit, solid; direct projection, dashed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.8))
    tables = [r for r in result.get("tables", []) if "sky_rel_rmse" in r]
    for el in SUN_ELEVATIONS:
        left.loglog([r["seconds"] for r in tables], [r["sky_rel_rmse"][str(el)] for r in tables], "o-",
                    label=f"sun {el:g} deg")
    for r in tables:
        left.annotate(r["size"], (r["seconds"], r["sky_rel_rmse"]["45.0"]), fontsize=7, textcoords="offset points",
                      xytext=(4, 4))
    left.set_xlabel("precompute seconds (cold)")
    left.set_ylabel("sky radiance rel. RMSE vs reference")
    left.grid(True, which="both", alpha=0.3)
    left.legend(fontsize=7)
    rows = result.get("sh", [])
    for sky, colour in (("cie", "C0"), ("atmosphere", "C1")):
        pts = [r for r in rows if r["sky"] == sky]
        for how, style in (("fit", "-"), ("projection", "--")):
            worst = [max(v["rel_rmse"] for e, v in r["irradiance_error"][how].items() if float(e) >= 0.0)
                     for r in pts]
            right.semilogy([r["bands"] for r in pts], worst, style, color=colour, marker="o",
                           label=f"{sky}, {'fit' if how == 'fit' else 'projected'}")
        right.semilogy([r["bands"] for r in pts], [r["irradiance_error"]["fit"]["-4.0"]["rel_rmse"] for r in pts],
                       ":", color=colour, marker="x", label=f"{sky}, fit, sun -4 deg")
    right.set_xlabel("SH bands L")
    right.set_ylabel("irradiance rel. RMSE, worst day sun")
    right.grid(True, which="both", alpha=0.3)
    right.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--sections", default="tables,sh,relight")
    parser.add_argument("--bands", type=int, default=8)
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--materials", default="1,16,64")
    parser.add_argument("--json", default=os.path.join(ROOT, "bench", "results", "sky.json"))
    parser.add_argument("--plot", default=os.path.join(ROOT, "docs", "sky_bench.png"),
                        help="PNG of both error curves (matplotlib, bench/requirements.txt); '' for none")
    args = parser.parse_args()
    sections = args.sections.split(",")
    result = {"machine": machine(), "reference_sizes": {k: getattr(REFERENCE, k)
                                                       for k in atm.TableSizes.__dataclass_fields__}}
    if os.path.exists(args.json):  # keep the sections not rerun this time
        with open(args.json) as f:
            old = json.load(f)
        result.update({k: v for k, v in old.items() if k in ("tables", "direction_rule", "sh", "relight")
                       and k.replace("direction_rule", "tables") not in sections})
        for key in ("section_seconds", "section_load_average"):
            result[key] = {k: v for k, v in old.get(key, {}).items() if k not in sections}
    seconds = result.setdefault("section_seconds", {})
    for name, run in (("tables", bench_tables), ("sh", lambda: bench_sh(args.bands)),
                      ("relight", lambda: bench_relight([int(x) for x in args.materials.split(",")], args.frames))):
        if name in sections:
            # 1-minute load average at the start: the machine may be shared, timings are wall clock.
            result.setdefault("section_load_average", {})[name] = os.getloadavg()[0]
            started = time.perf_counter()
            result[name] = run()
            if name == "tables":
                result["direction_rule"] = bench_direction_rule()
            seconds[name] = time.perf_counter() - started
    os.makedirs(os.path.dirname(args.json), exist_ok=True)
    with open(args.json, "w") as f:
        json.dump(result, f, indent=1, default=float)
    print(f"\nwrote {args.json} ({sum(seconds.values()):.0f} s over the sections in it)")
    if args.plot:
        plot(result, args.plot)


if __name__ == "__main__":
    main()
