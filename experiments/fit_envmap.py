"""Recover an environment map from images of a sphere (diffenv.fit), against Mitsuba's prb.

    python -m experiments.fit_envmap [--resolution 16] [--size 48] [--iterations 80]
        [--views 1 3 6] [--ref-spp 64] [--lr 0.05] [--no-recovery] [--no-peer] [--no-stiff]
        [--peer-height 128] [--peer-views 12] [--peer-size 256] [--peer-iterations 400]
        [--sky [--sky-resolution 128] [--sky-views 12] [--sky-size 256] [--sky-alpha A]
         [--sky-sun R]]
        [-o experiments/results]

Bigger recovery runs (files with a ``_cube<N>`` suffix): ``--resolution 64 --size 128
--no-peer --no-stiff``. Four studies, all written atomically to the output folder:

1. Cube-map recovery (``fit_envmap.md``, ``.png``, ``fit_envmap_error_K<k>.png``): a baked
   procedural checker (6×N² cube map) seen by K = 1, 3, 6 cameras on a unit mirror sphere;
   targets by Mitsuba's ``path`` integrator (:func:`diffenv.reference.reference`) and, as a
   control, by diffenv itself (16 spp); PSNR (peak = the truth's max) over the texels the
   views see (:func:`diffenv.fit.texel_coverage`) against iterations and wall time (the
   PSNR's own time excluded).
2. The peer (``fit_envmap_peer.md``, ``.png``, ``_error.png``): a lat-long checker
   (``--peer-height`` × 2·that) from ``--peer-views`` Mitsuba-rendered views, with diffenv.fit
   (linear, clamped ≥ 0; prb's settings, shared samples, the defaults, shorter runs) and with
   Mitsuba's ``prb``, the ``envmap`` emitter's ``data`` as the parameter (mi.ad.Adam, same lr
   and betas, seed/seed_grad advanced each iteration; plain ``mi.render`` and frozen). Mitsuba
   stores ``data`` as (H, W + 2, 3) with halo columns (Mitsuba 3.9,
   ``src/emitters/envmap.cpp``): the error is measured on columns 1..W. Tables: the time to
   reach prb's final PSNR, s / iteration, peak RSS, the errors of the pole rows, and the
   seed-averaged gradient at the true map of each estimator (~0 for an unbiased one).
3. Stiff cases (``fit_envmap_stiff.md``, ``.png``): a sky with a sun 1e4 and 1e6 times brighter,
   log and linear parameterisations at lr 0.05 and 1.0: non-finite parameters, guarded gradient
   entries, and the PSNR of texels seen only at grazing angles.
4. Research scale (``--sky``; ``fit_envmap_sky<N>[_glossy<A>][_sun<R>].md``, ``.png``,
   ``_error.png``): a 6×N² cube map of ``procedural.Sky()`` (``--sky-sun``: another sun
   radiance, 0 for none) from K views of a mirror (or ``--sky-alpha`` GGX, the unbiased
   estimator) sphere, configurations of :data:`SKY_CONFIGS`: PSNR over seen
   texels, the sky PSNR away from the sun, the sun's power, time per iteration and peak RSS.
   Glossy fits also split the sky texels honestly (:func:`glossy_texel_classes`): resolved
   by the views or seen only through lobes wider than a texel, and dominated by the sun's
   highlight or not; ``--sky-profile`` times one iteration's parts; ``--sky-noise`` (instead
   of the fits, ``..._noise.md``) the 1-spp renders' noise by the pixels' brightness.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time

import diffenv  # noqa: F401  (sets the variant)
import drjit as dr
import mitsuba as mi
import numpy as np

from diffenv import procedural
from diffenv.fit import DEFAULT_COVERAGE_PRIOR, Target, decorrelated, fit, texel_coverage
from diffenv.io import write_image
from diffenv.maps import CubeMap, LatLongMap
from diffenv.reference import reference
from diffenv.render import render
from diffenv.scene import Material

from ._common import (PLAIN_ADAM, RESULTS, ErrorTracker, best_drop, peak_rss_mib,
                      provenance, psnr, reset_peak_rss, rim_mask, row_at, save_curves,
                      save_plot, sphere_scene, write_text)

#: Default cube face N (the recovery study's files carry no suffix at this size).
DEFAULT_RESOLUTION = 16


def mirror_scene(environment, views: int, size: int, envmap_height: int):
    """The unit mirror sphere under ``environment``, seen by the first ``views`` cameras."""
    return sphere_scene(Material("mirror"), environment, views, size, envmap_height)


# ------------------------------------------------------------------------------------------
#  1. Cube-map recovery from K views
# ------------------------------------------------------------------------------------------

def recovery_suffix(args) -> str:
    """File-name suffix of the recovery study: none at the default 6×16², else "_cube<N>"."""
    return "" if args.resolution == DEFAULT_RESOLUTION else f"_cube{args.resolution}"


def recovery_study(args, out):
    truth_map = procedural.bake(CubeMap, (6, args.resolution, args.resolution, 3),
                                procedural.environment("checker", squares=4))
    truth = np.asarray(truth_map.data.numpy()).reshape(truth_map.shape)
    curves, lines = {}, []
    lines.append("| K views | targets | seen texels | PSNR @1 | PSNR final (dB) | iterations | "
                 "wall time (s) |")
    lines.append("|---|---|---|---|---|---|---|")
    for views in args.views:
        scene = mirror_scene(CubeMap(truth), views, args.size, 4 * args.resolution)
        seen = texel_coverage(scene, spp=4)
        targets = {"mitsuba": [np.asarray(reference(scene, spp=args.ref_spp, camera=c))
                               for c in range(views)],
                   "diffenv": [np.asarray(render(scene, spp=16, seed=99, camera=c))
                               for c in range(views)]}
        for source, images in targets.items():
            scene.environment = CubeMap(truth)
            tracker = ErrorTracker.psnr("environment", truth, seen, args.eval_every)
            result = fit(scene, images, iterations=args.iterations, lr=args.lr, init=0.5,
                         seed=views, callback=tracker, log_interval=args.eval_every,
                         schedule=args.schedule)
            curves[(views, source)] = tracker.rows
            lines.append(f"| {views} | {source} | {int(seen.sum())} / {seen.size} | "
                         f"{row_at(tracker.rows, 1)[2]:.2f} | {tracker.rows[-1][2]:.2f} | "
                         f"{result.iterations} | {result.wall_times[-1]:.2f} |")
            if source == "mitsuba":
                fitted = np.asarray(result.params["environment"].numpy()).reshape(truth.shape)
                error = np.abs(fitted - truth) * seen[..., None]
                name = f"fit_envmap{recovery_suffix(args)}_error_K{views}.png"
                write_image(os.path.join(out, name),
                            CubeMap(error).to_cross(), srgb=False)

    def draw(axes):
        for (views, source), rows in curves.items():
            rows = np.array(rows)
            style = "-" if source == "mitsuba" else "--"
            axes[0].plot(rows[:, 0], rows[:, 2], style, label=f"K={views}, {source} targets")
            axes[1].plot(rows[:, 1], rows[:, 2], style, label=f"K={views}, {source} targets")
        axes[0].set_xlabel("iteration")
        axes[1].set_xlabel("wall time (s)")
        for axis in axes:
            axis.set_ylabel("PSNR over seen texels (dB)")
        axes[0].legend(fontsize=7)

    save_plot(os.path.join(out, f"fit_envmap{recovery_suffix(args)}.png"), draw)
    table_rows = ["", "PSNR (dB) against iterations / wall time (Mitsuba targets):", "",
                  "| K | iteration | wall time (s) | PSNR (dB) |", "|---|---|---|---|"]
    for (views, source), rows in curves.items():
        if source == "mitsuba":
            table_rows += [f"| {views} | {i} | {t:.2f} | {p:.2f} |" for i, t, p in rows]
    return lines + table_rows


# ------------------------------------------------------------------------------------------
#  4. Research scale: a 6×N² sky cube map from K Mitsuba-rendered views
# ------------------------------------------------------------------------------------------

#: Configurations of the sky study: name -> fit() keyword arguments (the rest are shared).
#: "defaults" = coarse-to-fine ("auto" levels), "warmup_cosine", coverage floor 0.1. TV on log
#: radiance damps what the renders cannot see: a pixel's footprint (~1.3° at 256²) spans ~1.5
#: texels of a 128² face, so a ± pattern of neighbouring texels changes no render and Adam's
#: noise walks it (at a sharp horizon, without TV, the sky PSNR falls by ~15 dB in the last
#: level).
#: fit()'s "auto" defaults differ by object (diffenv.fit.auto): behind the mirror the
#: coverage prior and no TV, behind a GGX sphere of alpha >= 0.1 TV relative to the targets
#: and no prior, so "defaults" names a different set-up in the mirror and the glossy studies;
#: the "former glossy defaults" entries fix the mirror's set-up for a glossy sphere.
SKY_CONFIGS = {
    "defaults (L2)": dict(),
    "the former glossy defaults (coverage prior, no TV)": dict(
        coverage_prior=DEFAULT_COVERAGE_PRIOR, smoothness=None),
    "the former glossy defaults, lr 0.2": dict(coverage_prior=DEFAULT_COVERAGE_PRIOR,
                                               smoothness=None, lr=0.2),
    "coverage prior, L2, TV 0.03": dict(loss="l2", smoothness=("tv", 0.03),
                                        coverage_prior=DEFAULT_COVERAGE_PRIOR),
    "defaults, L1, init targets": dict(loss="l1", init="targets"),
    "defaults, L1, TV 0.03, init targets": dict(loss="l1", smoothness=("tv", 0.03),
                                                init="targets"),
    "defaults, L1, TV 0.03": dict(loss="l1", smoothness=("tv", 0.03)),
    "defaults, L1": dict(loss="l1"),
    "defaults, L2, TV 0.03": dict(loss="l2", smoothness=("tv", 0.03)),
    # Behind the mirror the defaults' prior alone lets the sky drift after its best at the
    # finest level (the targets' noise): a light TV beside it holds it.
    "defaults, L2, TV 0.01": dict(loss="l2", smoothness=("tv", 0.01)),
    "defaults, L2, TV 0.003": dict(loss="l2", smoothness=("tv", 0.003)),
    # Through 15° lobes nearly every texel is finer than its pixels' footprints, so the
    # coverage prior diffuses the whole map (a glossy fit's horizon, blurred): TV alone keeps
    # the walk down and the edge sharp.
    "defaults, L2, TV 0.03, no coverage prior": dict(loss="l2", smoothness=("tv", 0.03),
                                                     coverage_prior=None),
    # The same weight relative to the targets' mean square (0.16 here: 0.2 · 0.16 ≈ 0.03),
    # which a brighter sky keeps.
    "defaults, L2, TV 0.2 of the targets' scale, no coverage prior": dict(
        loss="l2", smoothness=("tv", 0.2), smoothness_scale="targets", coverage_prior=None),
    "L1, TV 0.03, one level, constant lr, plain Adam": dict(
        PLAIN_ADAM, loss="l1", smoothness=("tv", 0.03)),
    "L2, one level, constant lr, plain Adam (the former defaults)": dict(PLAIN_ADAM,
                                                                          loss="l2"),
    # Glossy runs: a sun in the map makes every glossy view cost several times more (the
    # estimator samples it), so these render 3 of the 12 views per iteration.
    "defaults, L1, 3 views per iteration": dict(loss="l1", views_per_iteration=3),
    "defaults, L1, 3 views per iteration, lr 0.15": dict(loss="l1", views_per_iteration=3,
                                                         lr=0.15),
    "defaults, L1, 3 views per iteration, init targets": dict(loss="l1", views_per_iteration=3,
                                                              init="targets"),
    # The sun's power: from a flat start log-radiance Adam moves a texel by ≈ lr per step,
    # so reaching 2·10⁴ from 0.5 takes > 200 steps at lr 0.05; back-projection puts it in at
    # once (spread over the lobe where no camera sees the sun directly).
    "defaults, init targets": dict(init="targets"),
    "defaults, lr 0.2": dict(lr=0.2),
    # The relative MSE weighs every pixel by 1/y²: the sun's highlight (y ~ 10²–10³) no
    # longer outweighs the sky's pixels, so far from the sun the sky is fitted.
    "defaults, relative loss, lr 0.2": dict(loss="relative", lr=0.2),
    "defaults, relative loss": dict(loss="relative"),
    "defaults, relative loss, init targets": dict(loss="relative", init="targets"),
    "defaults, lr 0.2, TV 0.03": dict(lr=0.2, smoothness=("tv", 0.03)),
    "defaults, lr 0.2, TV 0.03, no coverage prior": dict(lr=0.2, smoothness=("tv", 0.03),
                                                         coverage_prior=None),
    "defaults, L2, TV 0.2 of the targets' scale, no coverage prior, lr 0.2": dict(
        loss="l2", smoothness=("tv", 0.2), smoothness_scale="targets", coverage_prior=None,
        lr=0.2),
    "defaults, relative loss, lr 0.2, TV 0.03": dict(loss="relative", lr=0.2,
                                                     smoothness=("tv", 0.03)),
    "defaults, relative loss, lr 0.2, TV 0.3": dict(loss="relative", lr=0.2,
                                                    smoothness=("tv", 0.3)),
    # Not a start a user has: how far the fit walks away from the answer on the gradients'
    # noise alone (one level, so that no coarse level renders a blurred sun).
    "from the true map, one level": dict(init="truth", levels=1),
    # Not a start a user has either: the true sun disk (texels above SUN_DISK_LEVEL) in the
    # flat 0.5 sky, to tell the sun's part of the problem from the sky's.
    "from the true sun in a flat sky, TV 0.03, one level": dict(
        init="true sun", smoothness=("tv", 0.03), levels=1),
    "from the true sun in a flat sky, defaults, one level": dict(init="true sun", levels=1),
    # The start a user has that does what the true sun does (diffenv.fit.sun): the sun's
    # direction from the targets, then the texels around it alone. Its "auto" loss is the
    # relative MSE (diffenv.fit.auto: the renders' noise is the highlight's).
    "init sun (defaults)": dict(init="sun"),
    "init sun, one level": dict(init="sun", levels=1),
    # ... with L2, whose gradient carries the highlight's noise to every texel under it:
    # coarse to fine the coarse levels render the start's sun as detail on top of their
    # upsampled θ (diffenv.fit.stage), and the finest level walks off on that noise.
    "init sun, L2": dict(init="sun", loss="l2"),
    "init sun, L2, one level": dict(init="sun", loss="l2", levels=1),
    "init sun, L2, lr 0.02": dict(init="sun", loss="l2", lr=0.02),
    "init sun, L2, TV 0.03, one level": dict(init="sun", loss="l2", smoothness=("tv", 0.03),
                                             levels=1),
    "init sun, L2, TV 0.03, one level, spp 4": dict(init="sun", loss="l2",
                                                    smoothness=("tv", 0.03), levels=1, spp=4),
}

#: Radiance above which a texel of the true sky belongs to the sun's disk and rim (the disk
#: is 2·10⁴, its glow below 5, the sky below 1).
SUN_DISK_LEVEL = 50.0


#: Texels closer to the sun's centre than 3 sun radii (its disk and rim with a margin) plus
#: two texels are scored as the sun: a pixel whose footprint straddles the sun's edge averages
#: it with the sky around it, so a fit can move a little of the sun's 2·10⁴ into a sky
#: texel within a footprint and a bilinear tap of it (×100 that texel's value) at almost no
#: change of the renders.
SUN_EXCLUSION_RADII = 3.0


def sun_exclusion_degrees(n: int) -> float:
    """The exclusion radius of :data:`SUN_EXCLUSION_RADII` for 6×n² faces (texel = 2/n rad
    at a face's centre)."""
    return SUN_EXCLUSION_RADII * procedural.Sky().sun_angular_radius + 2 * math.degrees(2 / n)


def cube_solid_angles(n: int) -> np.ndarray:
    """Solid angle of every texel of a 6×n² cube map (``[6, n, n]``; the face-centre
    approximation (2/n)² / (1 + a² + b²)^{3/2} at the texel centre (a, b))."""
    a = (np.arange(n) + 0.5) / n * 2 - 1
    b, a = np.meshgrid(a, a, indexing="ij")
    face = (2.0 / n) ** 2 / (1 + a * a + b * b) ** 1.5
    return np.broadcast_to(face, (6, n, n))


def sun_zone(truth_shape, sun_direction) -> np.ndarray:
    """Texels of a 6×n² cube map within :func:`sun_exclusion_degrees` of the sun."""
    n = truth_shape[1]
    directions = np.asarray(dr.ravel(CubeMap._texel_directions(truth_shape, 0.5, 0.5)).numpy(),
                            np.float64).reshape(6, n, n, 3)
    cos = np.clip(directions @ np.asarray(sun_direction, np.float64), -1, 1)
    return np.degrees(np.arccos(cos)) < sun_exclusion_degrees(n)


def sky_scores(truth, seen, sun_direction, classes=None):
    """Scores of a fitted cube map: PSNR over seen texels with the truth's max as peak (the
    project's metric); PSNR over the seen *sky* texels (farther than
    :func:`sun_exclusion_degrees` from the sun) with their own max as peak; and the relative
    error of the radiant power (radiance × solid angle) within that distance of the sun.
    With ``classes`` = (resolved, sun-dominated) (:func:`glossy_texel_classes`), two more:
    the sky PSNR over the resolved sky texels and over the unresolved ones that are not
    sun-dominated (each with its own max as peak)."""
    sun = sun_zone(truth.shape, sun_direction)
    sky = seen & ~sun
    weights = cube_solid_angles(truth.shape[1])[sun][:, None]
    power = float((truth[sun] * weights).sum())
    groups = [] if classes is None else [sky & classes[0], sky & ~classes[0] & ~classes[1]]

    def score(value):
        return (psnr(value, truth, seen), psnr(value, truth, sky),
                abs(float((value[sun] * weights).sum()) - power) / power if power > 0
                else math.nan) + tuple(
                    psnr(value, truth, group) if group.any() else math.nan for group in groups)
    return score, int(sky.sum()), int((seen & sun).sum())


#: A seen texel is "sun-dominated" when more than this share of the light that reaches the
#: pixels seeing it (weighted by how much they see it) comes from the sun zone: the data then
#: measure the sun's blurred highlight there, not the sky (:func:`glossy_texel_classes`).
SUN_DOMINATED_SHARE = 0.5
#: A seen texel is "resolved" when its probe contrast (:func:`diffenv.fit.coverage.probe`) is
#: at least this share of a point footprint's: a ± pattern of it and its neighbours changes
#: the expected renders. Below, the views see it only through footprints wider than it (a
#: glossy lobe spans ~15° of a 0.9° texel), which constrain local averages, not the texel.
RESOLVED_CONTRAST = 0.5


def glossy_texel_classes(scene, truth, seen, sun_zone, masks):
    """The seen texels split honestly for a glossy fit: (resolved, sun-dominated), boolean.

    A texel is sun-dominated when the pixels that see it receive mostly sun-zone light:
    Σ_p J_pi·m_p·y^sun_p / Σ_p J_pi·m_p·y_p > :data:`SUN_DOMINATED_SHARE` (y the render of
    the truth, y^sun that of its sun zone alone, J = ∂y/∂texel, m the fit's pixel masks
    ``[H, W]`` per camera; four diffenv renders per view). It is resolved when the fit's
    coverage probes give it a contrast ≥ :data:`RESOLVED_CONTRAST` × that of point
    footprints."""
    from diffenv.fit.coverage import POINT_CONTRAST, _weighted_gradient, probe
    from diffenv.fit.targets import build_views
    views = build_views("glossy_texel_classes", scene, [
        Target(np.zeros((c.height, c.width, 3), np.float32), camera=i, mask=masks[i])
        for i, c in enumerate(scene.cameras)], "l2")
    sun_only = np.where(sun_zone[..., None], truth, 0.0).astype(np.float32)
    light = {}
    for name, value in (("sun", sun_only), ("all", truth)):
        with dr.suspend_grad():
            images = [render(scene.replace(environment=CubeMap(value)), spp=16, seed=5 + i,
                             camera=view.camera).array for i, view in enumerate(views)]
        light[name] = _weighted_gradient(scene.replace(environment=CubeMap(truth)),
                                         "environment", views,
                                         lambda view, width: images[view.camera], 77)
    sun, total = (light[name].sum(axis=-1) for name in ("sun", "all"))
    dominated = seen & (sun > SUN_DOMINATED_SHARE * np.where(total > 0, total, np.inf))
    contrast = probe(scene.replace(environment=CubeMap(np.full_like(truth, 0.5))),
                     "environment", views).contrast
    return seen & (contrast >= RESOLVED_CONTRAST * POINT_CONTRAST), dominated


def iteration_profile(scene, images, value, repeats: int = 3) -> dict:
    """Seconds of one fit iteration's parts at the map ``value`` (every view, spp 1, the
    fit's decorrelated L2 data term on log radiance, then one Adam step on θ): the first
    call (compilation included) and the median of ``repeats`` warm ones, per part."""
    from diffenv.fit.loss import decorrelated
    targets = [mi.Float(np.asarray(image, np.float32).ravel()) for image in images]
    optimiser = dr.opt.Adam(lr=0.05)
    optimiser["theta"] = mi.TensorXf(np.log(value).astype(np.float32))
    times = {"primal renders": [], "gradient renders (forward)": [], "backward": [],
             "Adam step": []}
    for run in range(repeats + 1):
        theta = optimiser["theta"]
        fitted = scene.replace(parameters={"environment": dr.exp(theta)})
        marks = [time.perf_counter()]
        with dr.suspend_grad():
            primal = [render(fitted, spp=1, seed=1000 * run + c, camera=c, freeze=False)
                      for c in range(len(images))]
            dr.eval(primal)
            dr.sync_thread()
        marks.append(time.perf_counter())
        loss = mi.Float(0.0)
        for c, target in enumerate(targets):
            image = render(fitted, spp=1, seed=1000 * run + 500 + c, camera=c, freeze=False)
            dr.eval(image)
            loss += dr.mean(dr.square(decorrelated(image, primal[c]).array - target))
        dr.eval(loss)
        dr.sync_thread()
        marks.append(time.perf_counter())
        dr.backward(loss)
        dr.eval(dr.grad(theta))
        dr.sync_thread()
        marks.append(time.perf_counter())
        optimiser.step()
        dr.sync_thread()
        marks.append(time.perf_counter())
        for key, start, end in zip(times, marks, marks[1:]):
            times[key].append(end - start)
    return {key: (values[0], float(np.median(values[1:]))) for key, values in times.items()}


def sky_fit(scene, images, truth, score, config, args):
    """One fit of the sky study; returns (tracker rows, result, peak RSS MiB)."""
    scene.environment = CubeMap(truth)
    tracker = ErrorTracker("environment", truth.shape, args.eval_every, score)
    reset_peak_rss()
    settings = {"init": 0.5, "lr": args.sky_lr, **config}
    if isinstance(settings["init"], str) and settings["init"] == "truth":
        settings["init"] = truth
    elif isinstance(settings["init"], str) and settings["init"] == "true sun":
        disk = truth.max(axis=-1, keepdims=True) > SUN_DISK_LEVEL
        settings["init"] = np.where(disk, truth, 0.5).astype(truth.dtype)
    result = fit(scene, images, iterations=args.sky_iterations, seed=1, callback=tracker,
                 log_interval=args.eval_every, **settings)
    return tracker.rows, result, peak_rss_mib()


def sky_material(args) -> Material:
    """The sphere of the sky study: a mirror, or a GGX rough mirror of ``--sky-alpha``
    (white Fresnel, so that the sphere reflects all it receives, as the mirror)."""
    if args.sky_alpha is None:
        return Material("mirror")
    return Material("rough_mirror", color=(1.0, 1.0, 1.0), alpha=args.sky_alpha)


def sky_environment(args) -> procedural.Sky:
    """The sky study's procedural sky: the default one, or with ``--sky-sun``'s radiance."""
    return procedural.Sky() if args.sky_sun is None else procedural.Sky(sun_radiance=args.sky_sun)


def sky_name(args) -> str:
    """The sky study's file stem."""
    sun = args.sky_sun
    return f"fit_envmap_sky{args.sky_resolution}" + (
        "" if args.sky_alpha is None else f"_glossy{args.sky_alpha:g}") + (
        "" if sun is None else f"_sun{sun:g}") + ("_exact" if args.sky_exact_emitter else "")


def sky_scene(args):
    """The sky study's true cube map (numpy) and its scene."""
    n = args.sky_resolution
    truth_map = procedural.bake(CubeMap, (6, n, n, 3), sky_environment(args))
    truth = np.asarray(truth_map.data.numpy()).reshape(truth_map.shape)
    scene = sphere_scene(sky_material(args), CubeMap(truth), args.sky_views, args.sky_size,
                         None if args.sky_exact_emitter else 4 * n)
    return truth, scene


def sky_setup(args):
    """The sky study's truth, scene, seen texels, targets and reference time (s)."""
    views = args.sky_views
    truth, scene = sky_scene(args)
    seen = texel_coverage(scene, spp=4)
    start = time.perf_counter()
    images = [Target(np.asarray(reference(scene, spp=args.sky_ref_spp, camera=c)), camera=c,
                     mask=rim_mask(scene.cameras[c], args.sky_rim)) for c in range(views)]
    return truth, scene, seen, images, time.perf_counter() - start


def sky_sun_text(args) -> str:
    """The study's sun, in words."""
    sun = args.sky_sun
    if sun is None:
        return "sun 2·10⁴ of radius 2°"
    return "no sun (`--sky-sun 0`)" if sun == 0 else f"sun {sun:g} of radius 2°"


def sky_header(args, seen, counts, flat, reference_time, glossy) -> list[str]:
    """The sky study's description and the head of its table."""
    n, (sky_count, sun_count) = args.sky_resolution, counts
    exclusion = sun_exclusion_degrees(n)
    emitter = ("the cube map itself, diffenv's exact map emitter" if args.sky_exact_emitter
               else f"an envmap of {4 * n}×{8 * n}")
    lines = [
        f"Cube map 6×{n}² of `procedural.Sky()` ("
        f"{sky_sun_text(args)}, sky 0.1–1), "
        f"K = {args.sky_views} views of a unit sphere ({sky_material(args).kind}"
        f"{'' if args.sky_alpha is None else f', GGX α = {args.sky_alpha}, unbiased estimator'}"
        f"), {args.sky_size}² each, targets by Mitsuba's "
        f"`path` integrator at {args.sky_ref_spp} spp ({emitter}; "
        f"{reference_time:.0f} s for all views, not counted below). {args.sky_iterations} "
        f"iterations, lr {args.sky_lr}, log radiance, init 0.5, spp 1, decorrelated samples; "
        f"pixels where the sphere's normal is more than {args.sky_rim:g}° from the view ray "
        f"are masked out (`_common.rim_mask`: the rim's footprints are tens of degrees). "
        f"Seen texels: {int(seen.sum())} of {seen.size} ({sky_count} sky, "
        f"{sun_count} within {exclusion:.1f}° of the sun).", "",
        (f"PSNR (peak = the truth's max, the sun) says little here: the flat start already "
         f"scores {flat[0]:.1f} dB on it. The sky PSNR (the seen texels farther than "
         f"{exclusion:.1f}° from the sun, peak = their max) and the error of the "
         f"power within {exclusion:.1f}° of the sun are the informative scores (flat "
         f"start: {flat[1]:.1f} dB, {100 * flat[2]:.0f} %)."
         if args.sky_sun != 0 else
         f"Without a sun the PSNR over the seen texels (peak = the truth's max) is the score "
         f"(flat start: {flat[0]:.1f} dB); the sky PSNR leaves out the texels within "
         f"{exclusion:.1f}° of where the sun would be, and the \"sun power\" is the power "
         f"of the sky there.")]
    extra = ""
    if glossy is not None:
        lines += ["", glossy]
        extra = " resolved sky PSNR (dB) | unresolved sky PSNR, not sun-dominated (dB) |"
    return lines + ["", "| configuration | PSNR seen (dB) | its fall after its best (dB) | "
                    "sky PSNR (dB) | best sky PSNR (dB) | fall after best (dB) | sun power "
                    "error |" + extra + " unseen texels (moved) | wall time (s) | time to 32 "
                    "dB sky (s) | s / iteration | peak RSS (MiB) |",
                    "|---" * (12 + 2 * (glossy is not None)) + "|"]


def sky_row(name, rows, result, truth, rss) -> str:
    """One configuration's line of the sky table."""
    value = np.asarray(result.params["environment"].numpy()).reshape(truth.shape)
    unseen = result.unseen.get("environment")
    moved = "n/a" if unseen is None else f"{int(unseen.sum())} " \
        f"({int(np.any(np.abs(value[unseen] - 0.5) > 1e-6, axis=-1).sum())})"
    reach = next((r[1] for r in rows if r[3] >= 32), math.nan)
    per_iteration = (result.wall_times[-1] - result.wall_times[0]) / max(
        result.iterations - 1, 1)
    extra = "".join(f" {v:.2f} |" for v in rows[-1][5:])
    return (f"| {name} | {rows[-1][2]:.2f} | {best_drop(rows, 2):.2f} | {rows[-1][3]:.2f} | "
            f"{max(r[3] for r in rows):.2f} | {best_drop(rows, 3):.2f} | "
            f"{100 * rows[-1][4]:.1f} % |{extra} {moved} | {rows[-1][1]:.1f} | {reach:.1f} | "
            f"{per_iteration:.3f} | {rss:.0f} |")


def glossy_classes_text(classes, seen, counts) -> str:
    """What :func:`glossy_texel_classes` found, for the results file."""
    resolved, dominated = classes
    return (f"Seen texels of a glossy fit, honestly: the views see every texel above only "
            f"through GGX lobes ~15° wide (half width at half maximum of the reflected lobe at "
            f"α = 0.2) except where a camera sees the sky directly beside the sphere. "
            f"{int(resolved.sum())} of the {int(seen.sum())} seen texels are *resolved* "
            f"(probe contrast ≥ {RESOLVED_CONTRAST:g} × a point footprint's, "
            f"`glossy_texel_classes`); the others are constrained only as local averages. "
            f"{int(dominated.sum())} seen texels are *sun-dominated* (more than "
            f"{100 * SUN_DOMINATED_SHARE:.0f} % of the light in the pixels that see them "
            f"comes from the sun zone): the data there measure the sun's blurred highlight, "
            f"so they are in neither sky score. Sky texels: {counts[0]}.")


#: Samples per pixel of each of the two independent renders of :func:`squared_bias`.
BIAS_SPP = 32


def squared_bias(scene, views, value: np.ndarray, spp: int = BIAS_SPP) -> float:
    """The L2 data term of the map ``value`` without the renders' noise: the mean over the
    views of Σ_p m_p·(x¹_p − y_p)(x²_p − y_p) / Σ_p m_p for two renders x¹, x² of
    independent samples (E[(x¹ − y)(x² − y)] = (E x − y)², as the fit's decorrelated
    gradient), y the targets and m their masks (:class:`diffenv.fit.targets.View`)."""
    from diffenv.fit.targets import render_view
    probing = scene.replace(parameters={"environment": mi.TensorXf(
        np.ascontiguousarray(value, dtype=np.float32))})
    total = mi.Float(0.0)
    for view in views:
        first, second = (render_view(probing, view, spp, seed).array for seed in (11, 12))
        mask = 1.0 if view.mask is None else view.mask
        weight = 1.0 / (dr.width(first) if view.mask is None else dr.sum(view.mask))
        total = total + dr.sum((first - view.target) * (second - view.target) * mask) * weight
    return float(total.numpy()[0]) / len(views)


def mismatch_lines(scene, images, truth, finals: dict) -> list[str]:
    """How well the true map and the fitted ones explain the targets (:func:`squared_bias`):
    a fitted map below the truth is what the data term prefers to the truth."""
    from diffenv.fit.targets import build_views
    views = build_views("mismatch", scene, images, "l2")
    maps = {"the true map": truth, "the flat start (0.5)": np.full_like(truth, 0.5), **finals}
    bias = {name: squared_bias(scene, views, value) for name, value in maps.items()}
    lines = ["", f"The data term without the renders' noise (`squared_bias`: two independent "
             f"{BIAS_SPP}-spp renders per view, mean over masked pixels and views), of the "
             f"true map and of every fit's result. A fitted map *below* the truth explains "
             f"the targets better than the truth does: the L2 fit's minimum is not the true "
             f"map, whatever the optimiser.", "",
             "| map | (E x − y)² | / the true map's |", "|---|---|---|"]
    lines += [f"| {name} | {value:.4g} | {value / bias['the true map']:.3g} |"
              for name, value in bias.items()]
    return lines


def profile_lines(profile: dict, views: int) -> list[str]:
    """The table of :func:`iteration_profile`."""
    lines = ["", f"One iteration of the fit's work at the true map (every one of the {views} "
             f"views, spp 1, decorrelated L2 on log radiance; `iteration_profile`):", "",
             "| part | first call (s, compilation included) | warm (s, median of 3) |",
             "|---|---|---|"]
    lines += [f"| {key} | {first:.3f} | {warm:.3f} |" for key, (first, warm) in
              profile.items()]
    return lines


#: Brightness bands of :func:`noise_study` (lower bounds; the sky is below 1, the sun's
#: highlight through an α 0.2 lobe reaches ~10²).
NOISE_BANDS = (0.0, 1.0, 5.0, 50.0)


def noise_study(args, renders: int = 16) -> list[str]:
    """How the fit's 1-spp renders are noisy, by brightness: ``renders`` independent spp-1
    renders of the true map from camera 1 of the sky study (diffenv's estimator, as the fit
    renders), their per-pixel variance in bands of the pixel's brightness (from an
    independent 64-spp render), over the pixels the rim mask keeps."""
    truth, scene = sky_scene(args)
    camera = 1
    keep = rim_mask(scene.cameras[camera], args.sky_rim) > 0
    level = np.asarray(render(scene, spp=64, seed=1000, camera=camera)).mean(axis=-1)
    images = np.stack([np.asarray(render(scene, spp=1, seed=k, camera=camera))
                       for k in range(renders)])
    variance = images.var(axis=0, ddof=1).mean(axis=-1)
    total = variance[keep].sum()
    lines = [f"Camera {camera} of the sky study ({args.sky_size}², the true map), {renders} "
             f"independent spp-1 renders by diffenv (the fit's renders); bands by the pixel's "
             f"brightness in an independent 64-spp render, over the pixels the rim mask "
             f"keeps. Std: the root of the mean per-pixel variance (channels averaged).", "",
             "| brightness | pixels | mean | std | std / mean | share of the variance |",
             "|---|---:|---:|---:|---:|---:|"]
    edges = NOISE_BANDS + (math.inf,)
    for low, high in zip(edges[:-1], edges[1:]):
        band = keep & (level >= low) & (level < high)
        if not band.any():
            continue
        std = math.sqrt(variance[band].mean())
        lines.append(f"| [{low:g}, {high:g}) | {int(band.sum())} | {level[band].mean():.3g} | "
                     f"{std:.3g} | {std / level[band].mean():.3f} | "
                     f"{variance[band].sum() / total:.3f} |")
    return lines


def sky_study(args, out):
    """A 6×N² cube map of the procedural sky with its sun, from K views of a mirror sphere."""
    truth, scene, seen, images, reference_time = sky_setup(args)
    sun_direction = procedural.Sky().sun_direction
    glossy = None
    classes = None
    if args.sky_alpha is not None:
        classes = glossy_texel_classes(scene, truth, seen, sun_zone(truth.shape, sun_direction),
                                       [t.mask for t in images])
    score, sky_count, sun_count = sky_scores(truth, seen, sun_direction, classes)
    if classes is not None:
        glossy = glossy_classes_text(classes, seen, (sky_count, sun_count))
    curves, finals, lines = {}, {}, sky_header(args, seen, (sky_count, sun_count),
                                               score(np.full_like(truth, 0.5)), reference_time,
                                               glossy)
    for name in args.sky_configs or list(SKY_CONFIGS):     # in the order asked for
        config = SKY_CONFIGS[name]
        rows, result, rss = sky_fit(scene, images, truth, score, config, args)
        curves[name] = rows
        lines.append(sky_row(name, rows, result, truth, rss))
        value = np.asarray(result.params["environment"].numpy()).reshape(truth.shape)
        finals[name] = value
        if len(curves) == 1:
            error = np.abs(np.log(value) - np.log(truth)) * seen[..., None]
            write_image(os.path.join(out, f"{sky_name(args)}_error.png"),
                        np.clip(CubeMap(error).to_cross() / 2, 0, 1), srgb=False)
    save_curves(os.path.join(out, f"{sky_name(args)}.png"), curves,
                (3, "sky PSNR over seen texels (dB)"),
                (2, "PSNR over seen texels, peak = sun (dB)"))
    if args.sky_mismatch:
        lines += mismatch_lines(scene, images, truth, finals)
    if args.sky_profile:
        lines += profile_lines(iteration_profile(scene, [t.image for t in images], truth),
                               len(images))
    lines += ["", f"`{sky_name(args)}.png`: the scores against wall time; "
              f"`{sky_name(args)}_error.png`: |log fit − log truth| of the first fit over "
              f"the seen texels as a cross (white = a factor e²).", "",
              "Scores against wall time:", "",
              "| configuration | iteration | wall time (s) | PSNR seen (dB) | sky PSNR (dB) | "
              "sun power error |", "|---|---|---|---|---|---|"]
    for name, rows in curves.items():
        lines += [f"| {name} | {r[0]} | {r[1]:.1f} | {r[2]:.2f} | {r[3]:.2f} | "
                  f"{100 * r[4]:.1f} % |" for r in rows]
    return lines


# ------------------------------------------------------------------------------------------
#  2. The peer: Mitsuba prb with the envmap's data as the parameter
# ------------------------------------------------------------------------------------------

def _prb_step(scene, params, targets, seed):
    """One prb loss and gradient over every sensor: ``mi.render``'s body (Mitsuba 3.9,
    ``python/util.py``: the ``_RenderOp`` custom op with seed and seed_grad) without its two
    checks of the seed values, which read them and so cannot run in a frozen function."""
    from mitsuba.python.util import _RenderOp
    loss = mi.Float(0.0)
    for index, target in enumerate(targets):
        image = dr.custom(_RenderOp, scene, scene.sensors()[index], dict(params), params,
                          scene.integrator(), (seed, seed + 1), (1, 1))
        loss += dr.mean(dr.square(image - target), axis=None)
    loss = loss * (1.0 / len(targets))
    dr.backward(loss)
    return loss


def mitsuba_peer_fit(scene, images, truth, seen, args, frozen: bool, iterations: int):
    """Mitsuba prb fit of envmap.data (halo layout (H, W + 2, 3)) with mi.ad.Adam (same lr and
    betas as diffenv's), seed/seed_grad advanced every iteration, plain ``mi.render`` or the
    frozen :func:`_prb_step`; returns (tracker rows, the final real columns 1..W)."""
    height, width = truth.shape[:2]
    mscene, params, key = peer_scene(scene, truth.shape)
    opt = mi.ad.Adam(lr=args.lr, beta_1=0.9, beta_2=0.999)
    opt[key] = mi.TensorXf(np.full((height, width + 2, 3), 0.5, np.float32))
    params.update(opt)
    targets = [mi.TensorXf(image) for image in images]
    step = dr.freeze(_prb_step) if frozen else None
    # The start, as diffenv's callback reports it (iteration 0; prb's set-up is not timed).
    rows = [(0, 0.0, psnr(np.full(truth.shape, 0.5), truth, seen))]
    own, start = 0.0, time.perf_counter()
    for iteration in range(iterations):
        if frozen:
            step(mscene, params, targets, dr.opaque(mi.UInt32, 2 * iteration))
        else:
            loss = mi.Float(0.0)
            for index, target in enumerate(targets):
                image = mi.render(mscene, params, sensor=index, spp=1, seed=2 * iteration,
                                  seed_grad=2 * iteration + 1)
                loss += dr.mean(dr.square(image - target), axis=None)
            dr.backward(loss * (1.0 / len(targets)))
        opt.step()
        opt[key] = dr.fmax(opt[key], 0.0)     # non-negative radiance, as diffenv's linear mode
        params.update(opt)
        done = iteration + 1
        if done % args.eval_every == 0 or done == 1:
            dr.sync_thread()
            tick = time.perf_counter()
            data = np.asarray(opt[key].numpy()).reshape(height, width + 2, 3)[:, 1:width + 1]
            score = psnr(data, truth, seen)
            own += time.perf_counter() - tick
            rows.append((done, time.perf_counter() - start - own, score))
    final = np.asarray(opt[key].numpy()).reshape(height, width + 2, 3)[:, 1:width + 1]
    del mscene, params, opt
    return rows, final


def gradient_at_truth(scene, images, truth, seeds):
    """Seed-averaged texel gradient of the L2 loss at the true map (spp 1, all views), for
    diffenv with shared and with decorrelated samples and for Mitsuba prb (seed != seed_grad).

    At the truth the gradient of (E x − y)² is ~0 (up to the 64-spp targets' noise); what
    stays after averaging over seeds is the estimator's bias plus seed noise / sqrt(seeds).
    Returns {name: mean |gradient| per texel summed over channels, as an (H, W) array}.
    """
    targets = [mi.TensorXf(image) for image in images]
    views = len(scene.cameras)
    result = {}
    for name in ("shared", "decorrelated"):
        total = np.zeros(truth.shape)
        for seed in range(seeds):
            theta = mi.TensorXf(truth)
            dr.enable_grad(theta)
            probing = scene.replace(environment=LatLongMap(truth),
                                    parameters={"environment": theta})
            loss = mi.Float(0.0)
            for camera, target in enumerate(targets):
                image = render(probing, spp=1, seed=1000 + seeds * camera + seed, camera=camera)
                if name == "decorrelated":
                    with dr.suspend_grad():
                        primal = render(probing, spp=1, seed=500000 + seeds * camera + seed,
                                        camera=camera)
                    image = decorrelated(image, primal)
                loss += dr.mean(dr.square(image - target), axis=None)
            dr.backward(loss * (1.0 / views))
            total += np.asarray(dr.grad(theta).numpy()).reshape(truth.shape)
        result[f"diffenv, {name} samples"] = np.abs(total / seeds).sum(axis=-1)
    scene.environment = LatLongMap(truth)
    mscene, params, key = peer_scene(scene, truth.shape)
    height, width = truth.shape[:2]
    total = np.zeros((height, width + 2, 3))
    for seed in range(seeds):
        data = mi.TensorXf(np.concatenate([truth[:, -1:], truth, truth[:, :1]], axis=1))
        dr.enable_grad(data)
        params[key] = data
        params.update()
        loss = mi.Float(0.0)
        for camera, target in enumerate(targets):
            image = mi.render(mscene, params, sensor=camera, spp=1, seed=2 * seed + 1,
                              seed_grad=2 * seed + 2)
            loss += dr.mean(dr.square(image - target), axis=None)
        dr.backward(loss * (1.0 / views))
        total += np.asarray(dr.grad(data).numpy()).reshape(total.shape)
    # parameters_changed refreshes the halo from the real columns in a copy (Mitsuba 3.9,
    # src/emitters/envmap.cpp), so the halo columns of the leaf get no gradient: the real
    # columns are all of it.
    result["Mitsuba prb (seed != seed_grad)"] = np.abs(total[:, 1:width + 1] / seeds).sum(-1)
    return result


def peer_scene(scene, shape):
    """Mitsuba scene (prb, mirror sphere, envmap of ``shape``, one sensor per camera), its
    parameters and the envmap data key."""
    from diffenv.reference import envmap_dict
    height, width = shape[:2]
    description = {"type": "scene", "integrator": {"type": "prb", "max_depth": 3},
                   "sphere": {"type": "sphere", "bsdf": {"type": "conductor", "material": "none"}},
                   "emitter": envmap_dict((height, width, 3), 1.0, None)}
    for index, camera in enumerate(scene.cameras):
        description[f"sensor_{index}"] = camera.sensor_dict(1)
    mscene = mi.load_dict(description)
    params = mi.traverse(mscene)
    key = "emitter.data"
    assert tuple(params[key].shape) == (height, width + 2, 3), params[key].shape
    return mscene, params, key


#: How to read the peer study's tables (written below them).
PEER_READING = (
    "Reading the tables: \"shared samples\" (``decorrelate=False``) back-propagates the loss "
    "through the same spp-1 samples that give its value; its gradient is that of "
    "E[(x − y)²] = (E x − y)² + Var x (nonzero at the truth, last table), so it also flattens "
    "the render's variance at every checker edge a pixel straddles, and stalls. diffenv's "
    "default renders the primal image and the differentiated one with independent seeds, as "
    "Mitsuba's seed/seed_grad (diffenv/fit/loss.py, \"Decorrelated gradients\"). The two pole "
    "rows are seen only within π/(H − 1) of the poles, by few pixels, for both tools.")

#: The peer study's diffenv runs: name -> (fit() keyword arguments, share of the iterations).
PEER_RUNS = {
    "diffenv.fit, prb's settings (one level, constant lr, plain Adam)": (PLAIN_ADAM, 1.0),
    "diffenv.fit, prb's settings, shared samples": (dict(PLAIN_ADAM, decorrelate=False),
                                                      1.0),
    "diffenv.fit defaults (coarse-to-fine, warmup_cosine, coverage floor and prior, iterate "
    "average)": ({}, 1.0),
    # The shortest set-up: the back-projection (two spp-1 passes) and no coverage probes.
    "diffenv.fit, prb's settings, init targets": (dict(PLAIN_ADAM, init="targets"), 1.0),
    "diffenv.fit defaults, init targets (back-projection timed)": (dict(init="targets"), 1.0),
    "diffenv.fit defaults, init targets, 1/10 of the iterations": (dict(init="targets"), 0.1),
    "diffenv.fit defaults without the coverage prior": (dict(coverage_prior=None), 1.0),
    "diffenv.fit defaults + TV 0.03 (not prb's objective)": (
        dict(smoothness=("tv", 0.03)), 1.0),
    "diffenv.fit defaults, 1/4 of the iterations": ({}, 0.25),
    "diffenv.fit defaults, 1/10 of the iterations": ({}, 0.1),
}


def frozen_matches_plain(scene, images, truth, seen, args) -> float:
    """Max |difference| of envmap.data after 3 iterations of plain and frozen prb (same seeds)."""
    quick = argparse.Namespace(**{**vars(args), "eval_every": 10 ** 9})
    plain = mitsuba_peer_fit(scene, images, truth, seen, quick, False, 3)[1]
    frozen = mitsuba_peer_fit(scene, images, truth, seen, quick, True, 3)[1]
    return float(np.abs(plain - frozen).max())


def peer_study(args, out):
    height, views, size = args.peer_height, args.peer_views, args.peer_size
    truth_map = procedural.bake(LatLongMap, (height, 2 * height, 3),
                                procedural.environment("checker", squares=4))
    truth = np.asarray(truth_map.data.numpy()).reshape(truth_map.shape)
    scene = mirror_scene(LatLongMap(truth), views, size, height)
    seen = texel_coverage(scene, spp=4)
    images = [np.asarray(reference(scene, spp=args.ref_spp, camera=c)) for c in range(views)]
    curves, finals, rss, counts = {}, {}, {}, {}
    for name, frozen in (("Mitsuba prb, mi.render under dr.freeze", True),
                         ("Mitsuba prb, plain mi.render", False)):
        reset_peak_rss()
        curves[name], finals[name] = mitsuba_peer_fit(scene, images, truth, seen, args, frozen,
                                                      args.peer_iterations)
        rss[name], counts[name] = peak_rss_mib(), args.peer_iterations
    for name, (config, share) in PEER_RUNS.items():
        scene.environment = LatLongMap(truth)
        counts[name] = max(1, int(round(share * args.peer_iterations)))
        tracker = ErrorTracker.psnr("environment", truth, seen, args.eval_every)
        reset_peak_rss()
        result = fit(scene, images, iterations=counts[name], lr=args.lr,
                     parameterization="linear", callback=tracker, log_interval=args.eval_every,
                     **{"init": 0.5, **config})
        curves[name], rss[name] = tracker.rows, peak_rss_mib()
        finals[name] = np.asarray(result.params["environment"].numpy()).reshape(truth.shape)
    goal = max(curves[name][-1][2] for name in PRB_RUNS)      # the peer at its best
    check = frozen_matches_plain(scene, images, truth, seen, args)
    lines = peer_tables(curves, finals, truth, seen, goal, views, args, rss, counts, check)
    lines += gradient_table(gradient_at_truth(scene, images, truth, args.gradient_seeds),
                            args.gradient_seeds)
    peer_figures(out, curves, finals, truth, seen, goal)
    return lines + ["", PEER_READING, "", "`fit_envmap_peer.png`: PSNR over seen texels against "
                    "wall time and iterations; `fit_envmap_peer_error.png`, top to bottom: the "
                    "truth, then |fit − truth| of " + "; ".join(finals) + " (linear, 1 = white)."]


def _first_time(rows, goal: float) -> float:
    return next((t for _, t, p in rows if p >= goal), math.nan)


#: The two prb set-ups; the peer at its best is whichever reaches a goal first.
PRB_RUNS = ("Mitsuba prb, mi.render under dr.freeze", "Mitsuba prb, plain mi.render")


def peer_tables(curves, finals, truth, seen, goal, views, args, rss, counts, check) -> list[str]:
    """The peer study's PSNR / time table and its error-by-row summary."""
    height = truth.shape[0]
    interior = np.zeros_like(seen)
    interior[1:-1] = seen[1:-1]        # without the pole rows (barely observed, see below)
    prb_total = min(curves[name][-1][1] for name in PRB_RUNS)
    prb_reach = min(_first_time(curves[name], goal) for name in PRB_RUNS)
    best = max(p for name in PRB_RUNS for _, _, p in curves[name])
    prb_best = min(_first_time(curves[name], best) for name in PRB_RUNS)
    lines = [f"Lat-long {height}×{2 * height} checker (`procedural.environment('checker', "
             f"squares=4)`, 0.05 / 1), K = {views} views of a unit mirror sphere at "
             f"{args.peer_size}², targets: Mitsuba's path tracer at {args.ref_spp} spp. Both "
             f"tools: Adam lr {args.lr}, β = (0.9, 0.999), linear radiance clamped ≥ 0, init "
             f"0.5, spp 1 per view and iteration, L2, the same targets. Mitsuba: prb "
             f"(max_depth 3), the `envmap` emitter's `data` as the parameter, its "
             f"`independent` sampler (at 1 spp every sampler draws one uniform sample per "
             f"pixel); frozen and plain prb agree to {check:.1e} after 3 iterations. PSNR over "
             f"the {int(seen.sum())} seen texels (peak = the truth's max); the goal is prb at "
             f"its best: the higher final PSNR of its two set-ups, {goal:.2f} dB, first "
             f"reached by either at {prb_reach:.2f} s (the faster run: {prb_total:.1f} s); a "
             f"second goal is prb's best PSNR, {best:.2f} dB, first reached at "
             f"{prb_best:.2f} s. Times are taken at the start (iteration 0: diffenv's maps "
             f"after its set-up, e.g. the back-projection; prb's constant start at 0 s) and "
             f"at every evaluation (`--eval-every`), the "
             f"scoring's own time taken out; diffenv's clock starts at the `fit()` call "
             f"(back-projection, probes and first-use tracing and compilation counted; the "
             f"process's LLVM kernel cache on disk was warm for both tools).", "",
             "| method | iterations | start: PSNR (dB) / time (s) | final PSNR (dB) | best "
             "PSNR (dB) | fall after best (dB) | total time (s) | s / iteration | time to the "
             "goal (s) | prb's first time / this | prb's total time / this | time to prb's "
             "best (s) | prb's time to its best / this | final PSNR without the pole rows "
             "(dB) | peak RSS (MiB) |", "|---" * 15 + "|"]
    for name, rows in curves.items():
        reach = _first_time(rows, goal)
        lines.append(f"| {name} | {counts[name]} | {rows[0][2]:.2f} / {rows[0][1]:.2f} | "
                     f"{rows[-1][2]:.2f} | "
                     f"{max(p for _, _, p in rows):.2f} | {best_drop(rows):.2f} | "
                     f"{rows[-1][1]:.1f} | {rows[-1][1] / counts[name]:.3f} | {reach:.2f} | "
                     f"{prb_reach / reach:.1f}× | {prb_total / reach:.1f}× | "
                     f"{_first_time(rows, best):.2f} | "
                     f"{prb_best / _first_time(rows, best):.1f}× | "
                     f"{psnr(finals[name], truth, interior):.2f} | {rss[name]:.0f} |")
    lines += ["", "Mean |fitted − truth| by texel rows (averaged over columns and channels):",
              "", "| method | pole rows 0 and H − 1 | rows 1..H−2 | worst texel |",
              "|---|---|---|---|"]
    for name, value in finals.items():
        error = np.abs(value - truth).mean(axis=-1)
        lines.append(f"| {name} | {error[[0, -1]].mean():.4f} | {error[1:-1].mean():.4f} | "
                     f"{error.max():.3f} |")
    return lines


def gradient_table(grads: dict, seeds: int) -> list[str]:
    """The table of :func:`gradient_at_truth`'s results."""
    lines = ["", f"Texel gradient of the L2 loss **at the true map**, averaged over "
             f"{seeds} seeds (spp 1, every view); an unbiased estimator gives ~0 "
             f"there (seed noise / √{seeds} and the targets' noise):", "",
             "| estimator | mean over texels of abs(E[∇]) | the same, rows 1..H−2 |",
             "|---|---|---|"]
    for name, grad in grads.items():
        lines.append(f"| {name} | {grad.mean():.3e} | {grad[1:-1].mean():.3e} |")
    return lines


def peer_figures(out, curves, finals, truth, seen, goal) -> None:
    """``fit_envmap_peer.png`` (PSNR curves) and ``fit_envmap_peer_error.png`` (error maps)."""
    def draw(axes):
        for name, rows in curves.items():
            rows = np.array(rows)
            axes[0].plot(rows[:, 1], rows[:, 2], label=name)
            axes[1].plot(rows[:, 0], rows[:, 2], label=name)
        axes[0].axhline(goal, color="grey", lw=0.8, ls=":")
        axes[0].set_xlabel("wall time (s)")
        axes[1].set_xlabel("iteration")
        for axis in axes:
            axis.set_ylabel("PSNR over seen texels (dB)")
            axis.legend(fontsize=6)

    save_plot(os.path.join(out, "fit_envmap_peer.png"), draw)
    errors = [np.abs(finals[name] - truth) * seen[..., None] for name in finals]
    panel = np.concatenate([np.pad(e, ((1, 1), (1, 1), (0, 0)), constant_values=1.0)
                            for e in [truth] + errors], axis=0)
    zoom = max(1, 256 // panel.shape[1])        # texels as visible blocks
    write_image(os.path.join(out, "fit_envmap_peer_error.png"),
                np.repeat(np.repeat(panel, zoom, axis=0), zoom, axis=1), srgb=False)


# ------------------------------------------------------------------------------------------
#  3. Stiff cases
# ------------------------------------------------------------------------------------------

def stiff_study(args, out):
    height = 16
    lines = ["| sun / sky | parameterization | lr | non-finite params | guarded grad entries | "
             "final loss | PSNR seen (dB) | PSNR grazing-only (dB) |", "|---" * 8 + "|"]
    curves = {}
    for ratio in (1e4, 1e6):
        sky = procedural.bake(LatLongMap, (height, 2 * height, 3), procedural.environment(
            "sky", sun_radiance=(ratio,) * 3))
        truth = np.asarray(sky.data.numpy()).reshape(sky.shape)
        scene = mirror_scene(LatLongMap(truth), 1, args.size, height)
        strength = texel_coverage(scene, spp=4)
        seen = strength
        grazing = seen & ~texel_coverage(scene, spp=4, threshold=0.05)
        target = [np.asarray(render(scene, spp=16, seed=5))]
        for mode in ("log", "linear"):
            for lr in (0.05, 1.0):
                scene.environment = LatLongMap(truth)
                result = fit(scene, target, iterations=args.stiff_iterations, lr=lr, init=0.5,
                             parameterization=mode, loss="l2", log_interval=10)
                value = np.asarray(result.params["environment"].numpy()).reshape(truth.shape)
                finite = bool(np.all(np.isfinite(value)))
                graze = psnr(value, truth, grazing) if grazing.any() else math.nan
                lines.append(f"| {ratio:.0e} | {mode} | {lr} | {'none' if finite else 'YES'} | "
                             f"{result.nonfinite_gradients} | {result.losses[-1]:.4g} | "
                             f"{psnr(value, truth, seen):.2f} | {graze:.2f} |")
                curves[(ratio, mode, lr)] = result.losses

    def draw(axes):
        for (ratio, mode, lr), losses in curves.items():
            axis = axes[0] if ratio == 1e4 else axes[1]
            axis.semilogy(np.arange(1, len(losses) + 1), losses, label=f"{mode}, lr {lr}")
        for axis, ratio in zip(axes, (1e4, 1e6)):
            axis.set_title(f"sun {ratio:.0e} × sky")
            axis.set_xlabel("iteration")
            axis.set_ylabel("L2 loss")
            axis.legend(fontsize=7)

    save_plot(os.path.join(out, "fit_envmap_stiff.png"), draw)
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--resolution", type=int, default=DEFAULT_RESOLUTION,
                        help="cube face N (lat-long N×2N)")
    parser.add_argument("--size", type=int, default=48, help="image width = height")
    parser.add_argument("--iterations", type=int, default=80)
    parser.add_argument("--stiff-iterations", type=int, default=40)
    parser.add_argument("--views", type=int, nargs="+", default=[1, 3, 6])
    parser.add_argument("--ref-spp", type=int, default=64)
    parser.add_argument("--lr", type=float, default=0.05)
    parser.add_argument("--schedule", default="constant", choices=("constant", "cosine",
                                                                   "exponential"),
                        help="lr schedule of the cube-map recovery fits")
    parser.add_argument("--eval-every", type=int, default=5)
    parser.add_argument("--peer-height", type=int, default=128, help="peer lat-long rows")
    parser.add_argument("--peer-views", type=int, default=12)
    parser.add_argument("--peer-size", type=int, default=256, help="peer image width = height")
    parser.add_argument("--peer-iterations", type=int, default=400)
    parser.add_argument("--gradient-seeds", type=int, default=8,
                        help="seeds averaged for the gradient-at-the-truth check (peer study)")
    parser.add_argument("--no-recovery", action="store_true")
    parser.add_argument("--no-peer", action="store_true")
    parser.add_argument("--no-stiff", action="store_true")
    parser.add_argument("--sky", action="store_true", help="run the sky study (research scale)")
    parser.add_argument("--sky-resolution", type=int, default=128, help="cube face N")
    parser.add_argument("--sky-views", type=int, default=12)
    parser.add_argument("--sky-size", type=int, default=256, help="image width = height")
    parser.add_argument("--sky-iterations", type=int, default=600)
    parser.add_argument("--sky-lr", type=float, default=0.05)
    parser.add_argument("--sky-ref-spp", type=int, default=1024)
    parser.add_argument("--sky-rim", type=float, default=60.0,
                        help="mask out sphere pixels whose normal is beyond this angle (°)")
    parser.add_argument("--sky-alpha", type=float, default=None,
                        help="a GGX rough mirror of this alpha instead of the mirror")
    parser.add_argument("--sky-sun", type=float, default=None,
                        help="the sky's sun radiance (default: procedural.Sky()'s 2e4; 0: no "
                             "sun, its glow included)")
    parser.add_argument("--sky-exact-emitter", action="store_true",
                        help="targets from the cube map itself (diffenv's exact map emitter) "
                             "instead of Mitsuba's envmap of it resampled to 4N rows")
    parser.add_argument("--sky-mismatch", action="store_true",
                        help="score the true and the fitted maps against the targets "
                             "(squared_bias)")
    parser.add_argument("--sky-profile", action="store_true",
                        help="time one iteration's parts (forward, backward, Adam)")
    parser.add_argument("--sky-noise", action="store_true",
                        help="the sky study's 1-spp render noise by brightness only (its own "
                             "file, <sky name>_noise.md; no fits)")
    parser.add_argument("--sky-configs", nargs="+", default=None, choices=list(SKY_CONFIGS),
                        help="run only these of SKY_CONFIGS (their names), in this order "
                             "(the first one's error map is drawn)")
    parser.add_argument("-o", "--output", default=str(RESULTS))
    args = parser.parse_args(argv)
    os.makedirs(args.output, exist_ok=True)
    header = provenance("fit_envmap", sys.argv[1:] if argv is None else argv)
    if not args.no_recovery:
        lines = recovery_study(args, args.output)
        write_text(os.path.join(args.output, f"fit_envmap{recovery_suffix(args)}.md"),
                   "# Cube-map recovery from K mirror-sphere views\n\n" + header +
                   f"Cube map 6×{args.resolution}², images {args.size}², {args.iterations} "
                   f"iterations, lr {args.lr} ({args.schedule} schedule), log radiance, "
                   f"init 0.5, spp 1.\n\n" + "\n".join(lines) +
                   "\n")
    if not args.no_peer:
        lines = peer_study(args, args.output)
        write_text(os.path.join(args.output, "fit_envmap_peer.md"),
                   "# diffenv.fit vs Mitsuba prb (envmap data)\n\n" + header + "\n".join(lines)
                   + "\n")
    if args.sky_noise:
        write_text(os.path.join(args.output, f"{sky_name(args)}_noise.md"),
                   f"# The 1-spp render noise of the sky study ({sky_material(args).kind} "
                   f"sphere)\n\n" + header + "\n".join(noise_study(args)) + "\n")
    elif args.sky:
        lines = sky_study(args, args.output)
        write_text(os.path.join(args.output, f"{sky_name(args)}.md"),
                   f"# A 6×{args.sky_resolution}² sky from {args.sky_views} views of a "
                   f"{sky_material(args).kind} sphere\n\n" + header + "\n".join(lines) + "\n")
    if not args.no_stiff:
        lines = stiff_study(args, args.output)
        write_text(os.path.join(args.output, "fit_envmap_stiff.md"),
                   "# Stiff cases: bright suns, high learning rates\n\n" + header +
                   "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
