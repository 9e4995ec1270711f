"""Prefiltered environment lighting against Mitsuba's path tracer: bias, speed and fitting.

    python -m experiments.prefiltered [--size 128] [--mitsuba-spp 1 4 16 64 256]
        [--reference-spp 1024] [--sun-radiances 0 20] [--fit-views 1 3 6]
        [--fit-iterations 200] [--no-compare] [--no-fit] [-o experiments/results]

1. Comparison (``prefiltered.md``, ``.png``, ``.json``): :func:`diffenv.compare.compare` on the
   glossy seed spheres (scenes/glossy_sphere_a005/_a02/_a05.toml, GGX α = 0.05, 0.2, 0.5) and
   the sky-lit orange (scenes/orange_sky.toml, order-2 SH irradiance) under the seed sky and
   the same sky with its ``sun_radiance`` replaced by each of ``--sun-radiances``
   (:func:`scene_variant`: the same TOML text with that one parameter overridden). diffenv
   renders at 16 and 64 spp; more spp only anti-alias its pixels, so its 64-spp error is its
   *bias*. Reported per scene and environment: the relMSE of both, the reference's own noise,
   the share of diffenv's bias at the sphere's rim, the equal-error speed-up (warm, and on the
   first call, which builds the prefiltered lighting; :func:`compile_kernels` compiles the
   kernels beforehand), and N*, the spp at which Mitsuba's relMSE equals diffenv's bias: the
   bias is called visible when N* < ``VISIBLE_SPP`` (a path-traced image of more spp is then
   closer to the truth than the prefiltered one).
2. Fit (``prefiltered_fit.md``, ``.png``, ``.json``): recover a 6×N² cube map
   (:func:`diffenv.fit.fit`, log radiance, constant start 0.5, spp 1) from renders of a mirror
   sphere and of the α = 0.2 glossy sphere (fitted with each estimator: unbiased and
   prefiltered), by Mitsuba's path tracer and by diffenv itself
   (the control: no model mismatch), each from K = ``--fit-views`` views (the first K of
   ``experiments._common.CAMERA_ORIGINS``: ±z, ±x, ±y). The truth is a smooth sky
   (:func:`truth_cube`). Error: PSNR over the texels the K views of a *mirror* sphere see (the
   same set for both objects) against wall time, the PSNR's own time excluded.

Every output is written atomically (diffenv.io).
"""

from __future__ import annotations

import argparse
import math
import sys
import tomllib
from dataclasses import asdict
from pathlib import Path

import diffenv  # noqa: F401  (sets the variant)
import numpy as np

from diffenv import procedural
from diffenv.compare import RELMSE_EPSILON, compare, equal_error_speedup, reference_halves
from diffenv.fit import DEFAULT_COVERAGE_PRIOR, fit, texel_coverage
from diffenv.io import write_figure, write_json_atomic
from diffenv.maps import CubeMap
from diffenv.reference import reference
from diffenv.render import clear_lighting_cache, render
from diffenv.scene import Material, Scene
from diffenv.scene_toml import load_scene, scene_from_dict

from ._common import (CAMERA_ORIGINS, RESULTS, ErrorTracker, provenance, row_at, sphere_scene,
                      write_text)

ROOT = Path(__file__).resolve().parent.parent
SCENE_DIR = ROOT / "scenes"
#: (scene file stem, GGX α or None for the SH-lit diffuse orange).
SCENES = (("glossy_sphere_a005", 0.05), ("glossy_sphere_a02", 0.2), ("glossy_sphere_a05", 0.5),
          ("orange_sky", None))
#: Mitsuba spp under which an equal-error spp N* makes the bias "visible" (module docstring).
VISIBLE_SPP = 64
#: diffenv's spp: 16 (the headline point) and 64 (its error there is the bias: the 16-spp
#: number still holds pixel-sampling noise where the orange's bump detail is sub-pixel).
DIFFENV_SPP = (16, 64)
#: The sphere's rim: pixels beyond this fraction of the projected radius (view angles beyond
#: ≈ asin(0.8) = 53°), the silhouette and the background (where diffenv's error is ~0).
RIM_FRACTION = 0.8
#: Roughness of the glossy sphere in the fit study.
FIT_ALPHA = 0.2


# ------------------------------------------------------------------------------------------
#  1. Comparison
# ------------------------------------------------------------------------------------------

def scene_variant(name: str, sun_radiance: float | None) -> Scene:
    """Seed scene ``name``; with ``sun_radiance`` given, the same file with its sky's
    ``sun_radiance`` parameter replaced (everything else, the map type and resolution
    included, as the file says)."""
    path = SCENE_DIR / f"{name}.toml"
    if sun_radiance is None:
        return load_scene(path)
    description = tomllib.loads(path.read_text(encoding="utf-8"))
    environment = description["environment"]
    if environment.get("pattern") != "sky":
        raise ValueError(f"scene_variant(): {path} has no procedural sky to change "
                         f"(pattern {environment.get('pattern')!r})")
    environment.setdefault("params", {})["sun_radiance"] = float(sun_radiance)
    # The reference cache hashes the map's texels (diffenv/reference/cache.py, scene_digest), so
    # the variant never reuses the seed scene's reference.
    return scene_from_dict(description, base_dir=str(SCENE_DIR),
                           source=f"{path} [sun_radiance = {sun_radiance:g}]")


def compile_kernels(scene: Scene) -> None:
    """Render once, untimed, with a copy of the environment (a new tensor, so the lighting
    cache misses and the prefilter runs): compiles every kernel the first timed call uses."""
    # a new, evaluated variable with the same texels
    probe = scene.replace(parameters={"environment": np.asarray(scene.environment.data.numpy())})
    for spp in DIFFENV_SPP:
        np.asarray(render(probe, spp=spp, seed=12345))
    clear_lighting_cache()


def spp_label(crossing: dict) -> str:
    """N* as text: '< 1' (Mitsuba's 1 spp already wins), '≈ N', '≈ N (extrap.)' or, when
    Mitsuba's last points stopped improving, '> N (flat)' with N its largest spp."""
    if crossing["kind"] == "at_most":
        return "< 1"
    if crossing["kind"] == "at_least":
        return f"> {crossing['mitsuba_time']:.3g} (flat)"
    suffix = " (extrap.)" if crossing["kind"] == "extrapolated" else ""
    return f"≈ {crossing['mitsuba_time']:.3g}{suffix}"


def rim_share(scene: Scene, image: np.ndarray, truth: np.ndarray) -> float:
    """Share of the relMSE of ``image`` in the pixels at or beyond ``RIM_FRACTION`` of the
    projected radius of the unit sphere at the origin (pinhole camera, horizontal fov)."""
    cam = scene.camera(0)
    distance = float(np.linalg.norm(np.subtract(cam.origin, cam.target)))
    radius = (math.tan(math.asin(1.0 / distance)) / math.tan(math.radians(cam.fov) / 2)
              * cam.width / 2)
    y, x = np.mgrid[:cam.height, :cam.width]
    r = np.hypot(x + 0.5 - cam.width / 2, y + 0.5 - cam.height / 2)
    error = ((image - truth) ** 2 / (truth ** 2 + RELMSE_EPSILON)).mean(axis=-1)
    return float(error[r >= RIM_FRACTION * radius].sum() / error.sum())


def run_compare(environments: list, size: int, mitsuba_spp: tuple, reference_spp: int,
                repeats: int) -> list[dict]:
    """One row per (environment, scene); ``environments`` = [(label, sun_radiance | None)]."""
    rows = []
    for label, sun in environments:
        for name, alpha in SCENES:
            scene = scene_variant(name, sun)
            for cam in scene.cameras:
                cam.width = cam.height = size
            compile_kernels(scene)
            # this study is the preview's; both estimators: experiments/estimators.py
            result = compare(scene, out_dir=None, diffenv_spp=DIFFENV_SPP,
                             mitsuba_spp=mitsuba_spp, reference_spp=reference_spp,
                             repeats=repeats, name=name, estimators=("prefiltered",))
            ours = {m.spp: m for m in result.measurements if m.renderer == "diffenv"}
            curve = sorted((m for m in result.measurements if m.renderer == "mitsuba"),
                           key=lambda m: m.spp)
            time_curve = [(m.time_s, m.relmse) for m in curve]
            # Only the first diffenv point pays the prefilter (the lighting is cached after
            # it): the others' first call is that prefilter cost plus their warm render.
            head = ours[DIFFENV_SPP[0]]
            prefilter_s = head.first_s - head.time_s
            speedups = {spp: {"warm": equal_error_speedup(m.relmse, m.time_s, time_curve),
                              "first_s": prefilter_s + m.time_s,
                              "first": equal_error_speedup(m.relmse, prefilter_s + m.time_s,
                                                           time_curve)}
                        for spp, m in ours.items()}
            # Mitsuba's error at N spp is σ²(1/N + 1/N_ref) (its noise plus the reference's),
            # so the reference adds σ²/N_ref = e(N)·N/(N + N_ref) to *every* error, diffenv's
            # included: estimated from Mitsuba's largest spp.
            top = curve[-1]
            reference_noise = top.relmse * top.spp / (top.spp + reference_spp)
            bias = ours[max(DIFFENV_SPP)]
            crossing = equal_error_speedup(bias.relmse, 1.0,
                                           [(float(m.spp), m.relmse) for m in curve])
            # compare()'s own reference (seed 0, from the cache) and diffenv image (seed 0 + 2)
            truth = reference_halves(scene, reference_spp, seed=0)[0]
            image = np.asarray(render(scene, spp=bias.spp, seed=2))
            rows.append({
                "environment": label, "sun_radiance": sun, "scene": name, "alpha": alpha,
                "diffenv": ours, "curve": curve, "speedups": speedups,
                "prefilter_s": prefilter_s, "reference_noise": reference_noise,
                "rim_share": rim_share(scene, image, truth), "crossing": crossing,
                # at_least: Mitsuba's error stopped falling, N* is unknown (not "visible").
                "visible": crossing["kind"] == "at_most" or (
                    crossing["kind"] != "at_least" and crossing["mitsuba_time"] < VISIBLE_SPP)})
            print(f"[prefiltered] {label:>16} {name:>20}: diffenv relMSE "
                  f"{head.relmse:.3g} / {bias.relmse:.3g}, N* {spp_label(crossing)}", flush=True)
    return rows


def _alpha_text(alpha) -> str:
    return "SH" if alpha is None else f"{alpha:g}"


def compare_markdown(rows: list, size: int, reference_spp: int) -> str:
    low, high = DIFFENV_SPP[0], max(DIFFENV_SPP)
    spps = [m.spp for m in rows[0]["curve"]]
    lines = [f"## Prefiltered lighting vs Mitsuba `path` ({size}×{size} pixels, reference "
             f"{reference_spp} spp, relative MSE)", "",
             f"diffenv at {low} and {high} spp: more spp only anti-alias its pixels, so its "
             f"{high}-spp error is its *bias*. Mitsuba at each spp. *ref. noise* = the "
             "reference's own noise, contained in every number of the row (σ²/N_ref, from "
             "Mitsuba's largest spp). *rim* = the share of diffenv's bias in the pixels beyond "
             f"{RIM_FRACTION:g} of the sphere's projected radius (view angles beyond ≈ 53°, "
             "the silhouette included).", "",
             f"| environment | scene | α | diffenv relMSE, {low} spp | diffenv relMSE, {high} "
             "spp (bias) | diffenv PSNR (dB) | " +
             " | ".join(f"Mitsuba {s} spp" for s in spps) + " | ref. noise | rim |",
             "|---|---|---:|---:|---:|---:|" + "---:|" * len(spps) + "---:|---:|"]
    for r in rows:
        ours = r["diffenv"]
        lines.append(f"| {r['environment']} | {r['scene']} | {_alpha_text(r['alpha'])} | "
                     f"{ours[low].relmse:.3g} | {ours[high].relmse:.3g} | "
                     f"{ours[high].psnr:.1f} | " +
                     " | ".join(f"{m.relmse:.3g}" for m in r["curve"]) +
                     f" | {r['reference_noise']:.2g} | {100 * r['rim_share']:.0f} % |")
    lines += ["", "Equal-error speed-up = Mitsuba's time to reach diffenv's relMSE / diffenv's "
              "time (Mitsuba's time interpolated log–log on its curve; *how* `at_most`: even "
              "Mitsuba's 1 spp is better, so its time bounds the speed-up from above; "
              "`extrapolated`: beyond Mitsuba's largest spp). *First call* = building the "
              "prefiltered lighting (GGX level or SH projection; the *prefilter* column) + "
              "the render, kernels already compiled. N* = the spp at which Mitsuba's relMSE "
              f"equals diffenv's bias ({high}-spp relMSE).", "",
              f"| environment | scene | α | diffenv warm, {low} / {high} spp (s) | prefilter "
              f"(s) | speed-up warm, {low} spp | speed-up warm, {high} spp | speed-up first "
              f"call, {low} spp | how ({low} spp) | N* (spp) | bias visible (N* < "
              f"{VISIBLE_SPP}) |",
              "|---|---|---:|---:|---:|---:|---:|---:|---|---:|---|"]
    for r in rows:
        ours, speed = r["diffenv"], r["speedups"]
        lines.append(f"| {r['environment']} | {r['scene']} | {_alpha_text(r['alpha'])} | "
                     f"{ours[low].time_s:.4f} / {ours[high].time_s:.4f} | "
                     f"{r['prefilter_s']:.3f} | {speed[low]['warm']['speedup']:.3g}× | "
                     f"{speed[high]['warm']['speedup']:.3g}× | "
                     f"{speed[low]['first']['speedup']:.3g}× | {speed[low]['warm']['kind']} | "
                     f"{spp_label(r['crossing'])} | {'yes' if r['visible'] else 'no'} |")
    lines += ["", f"**Rule.** The bias becomes visible at N spp once N > N*: a path-traced "
              f"image of more than N* spp is closer to the converged image than diffenv's, "
              f"so diffenv's difference is no longer hidden under the path tracer's noise. "
              f"It is called visible at a roughness when N* < {VISIBLE_SPP} (a "
              f"{VISIBLE_SPP}-spp path-traced preview already beats the prefiltered render).",
              ""]
    for label in dict.fromkeys(r["environment"] for r in rows):
        mine = [r for r in rows if r["environment"] == label]
        glossy = [r for r in mine if r["alpha"] is not None]
        visible = [f"{r['alpha']:g}" for r in glossy if r["visible"]]
        hidden = [f"{r['alpha']:g}" for r in glossy if not r["visible"]]
        per_alpha = "; ".join(f"α = {r['alpha']:g}: N* {spp_label(r['crossing'])}"
                              for r in glossy)
        text = f"- *{label}*: split-sum bias " + (
            f"visible at α = {', '.join(visible)}" if visible else "visible at no measured α")
        if hidden:
            text += (f"; hidden under the noise of a {VISIBLE_SPP}-spp render at "
                     f"α = {', '.join(hidden)}")
        text += f" ({per_alpha})."
        orange = next((r for r in mine if r["alpha"] is None), None)
        if orange is not None:
            text += (f" SH orange: N* {spp_label(orange['crossing'])}, "
                     f"{'visible' if orange['visible'] else 'not visible'}.")
        lines.append(text)
    return "\n".join(lines) + "\n"


def plot_compare(rows: list, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    labels = list(dict.fromkeys(r["environment"] for r in rows))
    fig, axes = plt.subplots(1, len(labels), figsize=(5.5 * len(labels), 4.5), squeeze=False,
                             sharey=True)
    for axis, label in zip(axes[0], labels):
        for k, r in enumerate(r for r in rows if r["environment"] == label):
            color, name = f"C{k}", f"{r['scene']} (α {_alpha_text(r['alpha'])})"
            axis.plot([m.time_s for m in r["curve"]], [m.relmse for m in r["curve"]], "o-",
                      color=color, ms=4, label=f"Mitsuba, {name}")
            ours = [r["diffenv"][spp] for spp in DIFFENV_SPP]
            axis.plot([m.time_s for m in ours], [m.relmse for m in ours], "s-", color=color,
                      ms=7, label=f"diffenv {'/'.join(map(str, DIFFENV_SPP))} spp, {name}")
            first = r["diffenv"][DIFFENV_SPP[0]]
            axis.plot([first.first_s], [first.relmse], "s", color=color, ms=7, mfc="none")
        axis.set_xscale("log")
        axis.set_yscale("log")
        axis.set_xlabel("render time (s); open square: diffenv's first call")
        axis.set_title(label)
        axis.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("relative MSE")
    axes[0][0].legend(fontsize=6)
    write_figure(path, fig, dpi=110)


def compare_json(rows: list) -> list[dict]:
    return [{**{k: v for k, v in r.items() if k not in ("diffenv", "curve")},
             "diffenv": [asdict(m) for m in r["diffenv"].values()],
             "mitsuba": [asdict(m) for m in r["curve"]]}
            for r in rows]


# ------------------------------------------------------------------------------------------
#  2. Fit: a cube map from a mirror sphere and from a glossy sphere, K views
# ------------------------------------------------------------------------------------------

def truth_cube(resolution: int) -> CubeMap:
    """The fit's truth: a smooth sky (a 20× sun of 8°, so the α = 0.2 lobe resolves it)."""
    radiance = procedural.environment("sky", sun_radiance=[20.0, 19.0, 17.0],
                                      sun_angular_radius=8.0, sun_direction=[0.45, 0.55, 0.7])
    return procedural.bake(CubeMap, (6, resolution, resolution, 3), radiance)


#: The glossy sphere's fits: with each estimator (the unbiased one has no model mismatch
#: with Mitsuba's targets; the prefiltered one has the split sum's).
GLOSSY_FITS = (f"glossy sphere (α = {FIT_ALPHA:g}, unbiased)",
               f"glossy sphere (α = {FIT_ALPHA:g}, prefiltered)")
#: Target sources of the fit study: Mitsuba's path tracer, and diffenv itself (the control:
#: no model mismatch, so what the fit cannot reach there is ill-conditioning, not bias).
TARGET_SOURCES = ("mitsuba", "diffenv")


def run_fit(material: Material, views: int, source: str, args, estimator: str = "unbiased"
            ) -> dict:
    truth_map = truth_cube(args.fit_resolution)
    truth = np.asarray(truth_map.data.numpy()).reshape(truth_map.shape)
    scene = sphere_scene(material, CubeMap(truth), views, args.fit_size, 4 * args.fit_resolution)
    scene.estimator = estimator     # the fit renders (and the control's targets) with it
    if source == "mitsuba":
        targets = [np.asarray(reference(scene, spp=args.fit_ref_spp, camera=c))
                   for c in range(views)]
    else:
        targets = [np.asarray(render(scene, spp=args.fit_ref_spp, seed=99, camera=c))
                   for c in range(views)]
    # The texels a *mirror* sphere sees from these views: the same set for both objects.
    seen = texel_coverage(sphere_scene(Material("mirror"), CubeMap(truth), views, args.fit_size,
                                       4 * args.fit_resolution), spp=4)
    scene.environment = CubeMap(truth)
    tracker = ErrorTracker.psnr("environment", truth, seen, args.eval_every)
    # One set-up for both objects (fit()'s "auto" would give the glossy sphere TV and no
    # coverage prior, diffenv.fit.auto): the comparison is of the objects, not the settings.
    result = fit(scene, targets, params=["environment"], iterations=args.fit_iterations,
                 lr=args.fit_lr, spp=1, init=0.5, seed=views, callback=tracker,
                 log_interval=args.eval_every, checkpoint_interval=None, comparison=False,
                 coverage_prior=DEFAULT_COVERAGE_PRIOR, smoothness=None)
    fitted = np.asarray(result.params["environment"].numpy()).reshape(truth.shape)
    losses = np.asarray(result.losses, dtype=np.float64)
    return {"views": views, "targets": source, "seen": int(seen.sum()),
            "texels": int(seen.size), "rows": tracker.rows, "iterations": result.iterations,
            "wall_time": result.wall_times[-1],
            # the loss averaged over the last tenth of the fit: its floor, without the noise
            "loss_floor": float(losses[-max(1, len(losses) // 10):].mean()),
            "peak_ratio": float(fitted.max() / truth.max())}


def _time_to(rows: list, goal: float) -> str:
    """Wall time at which the PSNR first reaches ``goal``, as text ('not reached')."""
    reached = next((t for _, t, p in rows if p >= goal), None)
    return "not reached" if reached is None else f"{reached:.2f}"


def _best(rows: list) -> float:
    return max(p for _, _, p in rows)


def fit_markdown(results: dict, args) -> str:
    lines = [f"## Cube-map recovery: mirror sphere vs glossy sphere (α = {FIT_ALPHA:g}), "
             "K views", "",
             f"6×{args.fit_resolution}² cube map (a smooth sky, sun 20× over 8°), K views of "
             f"{args.fit_size}² pixels from ±z, ±x, ±y (experiments/_common.py's CAMERA_ORIGINS), "
             f"diffenv.fit (log radiance, init 0.5, lr {args.fit_lr}, spp 1, decorrelated "
             f"gradients, {args.fit_iterations} iterations). Targets at {args.fit_ref_spp} "
             "spp: Mitsuba `path`, and diffenv itself as the control (no model mismatch). "
             "PSNR over the texels a mirror sphere sees from the K views (the same set for "
             "both objects; peak = the truth's max there); wall time without the PSNR's own "
             "cost. *Goal* = the lower of the two objects' best PSNRs at that K with Mitsuba "
             "targets; *time to goal* = the wall time at which each run first reaches it. "
             "*Loss floor* = the loss over the last 10 % of iterations; *peak* = the fitted "
             "map's max / the truth's max.", "",
             "| object | targets | K | seen texels | PSNR @ it 1 | PSNR @ 25 % (time) | "
             "PSNR @ 50 % (time) | final PSNR (dB) | best PSNR (dB) | wall time (s) | "
             "s / iteration | time to goal (s) | loss floor | peak |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    goals = {}
    for (name, source, views), r in results.items():
        if source == "mitsuba":
            goals[views] = min(goals.get(views, math.inf), _best(r["rows"]))
    for (name, source, views), r in results.items():
        rows = r["rows"]

        def at(fraction):
            target = fraction * r["iterations"]
            _, t, p = min(rows, key=lambda row: abs(row[0] - target))
            return f"{p:.2f} ({t:.2f} s)"

        lines.append(f"| {name} | {source} | {views} | {r['seen']} / {r['texels']} | "
                     f"{row_at(rows, 1)[2]:.2f} | {at(0.25)} | {at(0.5)} | {rows[-1][2]:.2f} | "
                     f"{_best(rows):.2f} | {r['wall_time']:.2f} | "
                     f"{r['wall_time'] / max(r['iterations'], 1):.4f} | "
                     f"{_time_to(rows, goals.get(views, math.inf))} | "
                     f"{r['loss_floor']:.3g} | {r['peak_ratio']:.2f} |")
    lines += ["", "The glossy fit sees the environment only through the GGX low-pass, so "
              "detail finer than the lobe (here the sun's 8° disk) is weakly determined "
              "whatever K. With the prefiltered estimator it pays the prefilter's quadrature "
              "(forward and adjoint) every view and iteration, and with Mitsuba targets the "
              "loss cannot fall below the split-sum model's mismatch: once it reaches that "
              "floor the optimiser can trade truth for mismatch at no cost in loss. The "
              "unbiased estimator has no such mismatch (its gradient is unbiased too; its "
              "noise at spp 1 is what the fit averages). Per estimator and K, glossy sphere:",
              ""]
    for glossy, views in ((name, v) for name in GLOSSY_FITS
                          for v in dict.fromkeys(v for (_, _, v) in results)):
        mitsuba = results.get((glossy, "mitsuba", views))
        control = results.get((glossy, "diffenv", views))
        if mitsuba is None or control is None:
            continue
        peak_it, _, peak = max(mitsuba["rows"], key=lambda row: row[2])
        lines.append(f"- {glossy}, K = {views}: with Mitsuba targets the PSNR peaks at "
                     f"{peak:.2f} dB "
                     f"(iteration {peak_it}) and ends at {mitsuba['rows'][-1][2]:.2f} dB, "
                     f"loss floor {mitsuba['loss_floor'] / control['loss_floor']:.2g}× the "
                     f"control's, fitted max {mitsuba['peak_ratio']:.2g}× the truth's; the "
                     f"control ends at {control['rows'][-1][2]:.2f} dB (best "
                     f"{_best(control['rows']):.2f}).")
    return "\n".join(lines) + "\n"


def plot_fit(results: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(TARGET_SOURCES), figsize=(6 * len(TARGET_SOURCES), 4.2),
                             sharey=True, squeeze=False)
    colours = {}
    for (name, source, views), r in results.items():
        axis = axes[0][TARGET_SOURCES.index(source)]
        colour = colours.setdefault(views, f"C{len(colours)}")
        rows = np.array(r["rows"])
        axis.plot(rows[:, 1], rows[:, 2], "-" if name.startswith("mirror") else "--",
                  color=colour, label=f"{name}, K = {views}")
    for axis, source in zip(axes[0], TARGET_SOURCES):
        axis.set_xscale("log")
        axis.set_xlabel("wall time (s, PSNR evaluation excluded)")
        axis.set_title(f"{source} targets: mirror (solid) vs glossy α = {FIT_ALPHA:g} (dashed)",
                       fontsize=9)
        axis.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("PSNR of the seen texels (dB)")
    axes[0][0].legend(fontsize=7)
    write_figure(path, fig, dpi=120)


# ------------------------------------------------------------------------------------------
#  Entry point
# ------------------------------------------------------------------------------------------

def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.prefiltered",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--size", type=int, default=128, help="image width and height")
    parser.add_argument("--mitsuba-spp", type=int, nargs="+", default=[1, 4, 16, 64, 256])
    parser.add_argument("--reference-spp", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=5, help="warm timed calls (median)")
    parser.add_argument("--sun-radiances", type=float, nargs="+", default=[0.0, 20.0],
                        help="sun radiance of the extra environments (the seed sky's is 2e4)")
    parser.add_argument("--fit-views", type=int, nargs="+", default=[1, 3, 6])
    parser.add_argument("--fit-resolution", type=int, default=16)
    parser.add_argument("--fit-size", type=int, default=48)
    parser.add_argument("--fit-iterations", type=int, default=200)
    parser.add_argument("--fit-lr", type=float, default=0.05)
    parser.add_argument("--fit-ref-spp", type=int, default=64)
    parser.add_argument("--eval-every", type=int, default=5)
    parser.add_argument("--no-compare", action="store_true")
    parser.add_argument("--no-fit", action="store_true")
    parser.add_argument("-o", "--out", default=str(RESULTS))
    args = parser.parse_args(argv)
    if any(not 1 <= v <= len(CAMERA_ORIGINS) for v in args.fit_views):
        parser.error(f"--fit-views: each K must be in 1..{len(CAMERA_ORIGINS)}, "
                     f"got {args.fit_views}")
    if any(not (math.isfinite(s) and s >= 0) for s in args.sun_radiances):
        parser.error(f"--sun-radiances: finite values >= 0 expected, got {args.sun_radiances}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    header = provenance("prefiltered", sys.argv[1:] if argv is None else argv)

    if not args.no_compare:
        environments = [("sky + sun 2·10⁴", None)] + [
            ("sky, no sun" if s == 0 else f"sky + sun {s:g}", s) for s in args.sun_radiances]
        rows = run_compare(environments, args.size, tuple(args.mitsuba_spp),
                           args.reference_spp, args.repeats)
        text = ("# Prefiltered lighting against Mitsuba, with and without the sun\n\n" + header
                + compare_markdown(rows, args.size, args.reference_spp))
        write_text(out / "prefiltered.md", text)
        write_json_atomic(out / "prefiltered.json", compare_json(rows))
        plot_compare(rows, out / "prefiltered.png")
        print(text)

    if not args.no_fit:
        results = {}
        glossy = Material("rough_mirror", alpha=FIT_ALPHA, color=(1.0, 1.0, 1.0))
        for views in args.fit_views:
            for source in TARGET_SOURCES:
                for name, material, estimator in (
                        ("mirror sphere", Material("mirror"), "unbiased"),
                        (GLOSSY_FITS[0], glossy, "unbiased"),
                        (GLOSSY_FITS[1], glossy, "prefiltered")):
                    r = run_fit(material, views, source, args, estimator)
                    results[(name, source, views)] = r
                    print(f"[prefiltered] fit {name}, {source} targets, K = {views}: "
                          f"best {_best(r['rows']):.2f} dB, final {r['rows'][-1][2]:.2f} dB",
                          flush=True)
        text = ("# Environment recovery from a glossy sphere, beside the mirror sphere\n\n" +
                header + fit_markdown(results, args))
        write_text(out / "prefiltered_fit.md", text)
        write_json_atomic(out / "prefiltered_fit.json",
                          [{"object": name, **r} for (name, _, _), r in results.items()])
        plot_fit(results, out / "prefiltered_fit.png")
        print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
