"""Recover height maps from images under several point lights (diffenv.fit), against Mitsuba's prb.

    python -m experiments.fit_bump [--resolution 16] [--size 48] [--iterations 100]
        [--angles -40 -15 15 40 | --lights N] [--ref-spp 64] [--lr 0.02] [--no-orange]
        [--sources ...] [--configs defaults former] [--peer] [-o experiments/results]

Research scale (files get a ``_<N>`` suffix): ``--resolution 256 --size 256 --lights 8
--no-orange --sources "mitsuba displaced" --iterations 600``. ``--lights N`` puts N point
lights on a ring around the camera's axis (elevation ``--light-elevation``) instead of rotating
the seed's light about +y by ``--angles``; ``--configs`` compares diffenv's defaults
(coarse-to-fine, warmup_cosine, coverage floor and prior) with the former ones (one level,
constant lr, plain Adam). ``--peer`` adds the peer study (``fit_bump_peer.md``): the orange's
``--peer-height`` × 2·that height map from the same lights, diffenv.fit against Mitsuba's
``prb`` with the ``bumpmap`` BSDF's texture as the parameter (mi.ad.Adam, the same lr and
betas, ``--peer-spp`` each), targets by Mitsuba's path tracer with ``bumpmap``;
``--peer-scale`` sets the orange's bump scale (the height amplitude).

Scenes: a diffuse quad (Mitsuba ``rectangle``, uv = ((x+1)/2, (y+1)/2), so dp/du = 2) with a
seeded ``bumps`` height pattern, and the orange (a diffuse sphere, poles on ±y, with ``dimples``;
a N × 2N height map). Lights: the seed's rotating point light, rotated about +y by each angle
of ``--angles`` (diffenv.render.light_rotation); each target is a :class:`~diffenv.fit.Target`
with its own light list. Targets by Mitsuba's path tracer with the object wrapped in Mitsuba's
``bumpmap`` (``[reference] bump = "bumpmap"``) and with real displacement of a tessellated mesh
(``"displaced"``), and as a control by diffenv itself. The fit starts from flat heights.

Errors, over the texels the views see (:func:`diffenv.fit.texel_coverage`):

* height error: RMS of (fit − mean) − (truth − mean) (heights are only defined up to a
  constant), in the units of the scaled height (world units);
* normal angular error: the mean angle between the normals (−∂h/∂x, −∂h/∂y, 1) of the fitted
  and the true height fields, with the derivatives taken per unit length of the surface
  (central differences of the periodic texels, times the texel density over |dp/du|; for the
  orange, the sphere's metric is ignored: it is the angle in the (u, v) chart, scaled by π).

Writes ``fit_bump<suffix>.md`` (error against iterations and wall time per scene, target
source and configuration, with time per iteration and peak RSS) and ``fit_bump<suffix>.png``
atomically.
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
from diffenv.fit import Target, fit, texel_coverage
from diffenv.reference import reference
from diffenv.render import light_rotation, render
from diffenv.scene import Light
from diffenv.scene_toml import scene_from_dict
from diffenv.shading.bump import HeightMap

from ._common import (PLAIN_ADAM, RESULTS, ErrorTracker, best_drop, peak_rss_mib, provenance,
                      reset_peak_rss, save_curves, write_text)

LIGHT = Light("point", position=(1.5, 1.0, 1.5), intensity=(6.0, 6.0, 6.0))


#: The configurations compared (``--configs``): name -> fit() keyword arguments.
CONFIGS = {
    "defaults": {},
    "former": PLAIN_ADAM,
    "photometric": dict(init="targets"),
}
CONFIG_NAMES = {"defaults": "defaults (coarse-to-fine, warmup_cosine, coverage floor and "
                            "prior, iterate average)",
                "former": "former defaults (one level, constant lr, plain Adam, last iterate)",
                "photometric": "defaults from the photometric-stereo start (init targets)"}
SOURCES = ("mitsuba bumpmap", "mitsuba displaced", "diffenv")


def rotated_lights(angle: float) -> list:
    rotation = light_rotation(angle)
    position = rotation @ mi.ScalarPoint3f(*LIGHT.position)
    return [Light("point", position=tuple(float(c) for c in position),
                  intensity=LIGHT.intensity)]


def ring_lights(count: int, elevation: float, distance: float, camera_z: float) -> list:
    """``count`` single-light sets on a ring around the camera axis (+z): elevation above the
    z = 0 plane in degrees, at ``distance`` from the origin, intensity scaled by distance² so
    that each lights the object as the seed's light does."""
    scale = (distance / float(np.linalg.norm(LIGHT.position))) ** 2
    sets = []
    for k in range(count):
        phi = 2 * math.pi * k / count
        e = math.radians(elevation)
        position = (distance * math.cos(e) * math.cos(phi), distance * math.cos(e) *
                    math.sin(phi), distance * math.sin(e))
        sets.append([Light("point", position=position,
                           intensity=tuple(float(c) * scale for c in LIGHT.intensity))])
    return sets


def light_sets(args) -> list:
    if args.lights:
        return ring_lights(args.lights, args.light_elevation, args.light_distance, 3.5)
    return [rotated_lights(a) for a in args.angles]


def quad_scene(args):
    scene = scene_from_dict({
        "camera": {"origin": [0, 0, 3.5], "fov": 40, "width": args.size, "height": args.size},
        "objects": [{"shape": "rectangle", "material": "diffuse", "color": [0.7, 0.7, 0.7]}]})
    heights = procedural.bumps(resolution=args.resolution, count=6, radius=0.2, seed=1)
    scene.objects[0].bump = HeightMap(heights, scale=0.05)
    return scene, 2.0, 2.0          # |dp/du|, |dp/dv| of the rectangle


def orange_scene(args):
    scene = scene_from_dict({
        "camera": {"origin": [0, 0, 4], "fov": 40, "width": args.size, "height": args.size},
        "objects": [{"shape": "sphere", "material": "diffuse", "color": [0.8, 0.32, 0.04],
                     "rotate": [-90, 0, 0]}]})
    heights = procedural.dimples(resolution=(args.resolution, 2 * args.resolution), count=60,
                                 radius=0.06, seed=7)
    scene.objects[0].bump = HeightMap(heights, scale=getattr(args, "bump_scale", 0.01))
    return scene, 2 * math.pi, math.pi   # |dp/du| at the equator, |dp/dv| of the unit sphere


def slopes(heights, scale, du_length, dv_length):
    """Surface slopes (∂h/∂x, ∂h/∂y) per unit length (periodic central differences)."""
    rows, cols = heights.shape
    d_du = (np.roll(heights, -1, axis=1) - np.roll(heights, 1, axis=1)) * (cols / 2)
    d_dv = (np.roll(heights, -1, axis=0) - np.roll(heights, 1, axis=0)) * (rows / 2)
    return d_du * scale / du_length, d_dv * scale / dv_length


def errors(fitted, truth, seen, scale, du_length, dv_length):
    a = fitted - fitted[seen].mean()
    b = truth - truth[seen].mean()
    height_rms = float(np.sqrt(np.mean(np.square((a - b)[seen])))) * scale
    fx, fy = slopes(fitted, scale, du_length, dv_length)
    tx, ty = slopes(truth, scale, du_length, dv_length)
    nf = np.stack([-fx, -fy, np.ones_like(fx)], -1)
    nt = np.stack([-tx, -ty, np.ones_like(tx)], -1)
    cos = np.sum(nf * nt, -1) / (np.linalg.norm(nf, axis=-1) * np.linalg.norm(nt, axis=-1))
    angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    return height_rms, float(angle[seen].mean())


def scene_setup(builder, args):
    """The scene, its true heights, scale, |dp/du|, |dp/dv|, light sets and seen texels."""
    scene, du_length, dv_length = builder(args)
    bump = scene.objects[0].bump
    truth = np.asarray(bump.data.numpy()).reshape(bump.shape[:2])
    sets = light_sets(args)
    scene.lights = sets[0]
    seen = np.zeros(truth.shape, bool)
    for lights in sets:
        seen |= texel_coverage(scene.replace(lights=lights), "objects.0.bump",
                               spp=4).reshape(truth.shape)
    return scene, truth, bump.scale, du_length, dv_length, sets, seen


def target_images(scene, sets, source: str, args) -> list:
    """The targets of ``source`` ("mitsuba bumpmap", "mitsuba displaced", "diffenv")."""
    lit = [scene.replace(lights=lights) for lights in sets]
    if source == "diffenv":
        return [np.asarray(render(view, spp=16, seed=3)) for view in lit]
    scene.reference.bump = source.split()[1]     # the copies share the reference settings
    return [np.asarray(reference(view, spp=args.ref_spp)) for view in lit]


def run_scene(name, builder, args):
    scene, truth, scale, du_length, dv_length, sets, seen = scene_setup(builder, args)
    bump = scene.objects[0].bump
    flat_rms, flat_angle = errors(np.zeros_like(truth), truth, seen, scale, du_length,
                                  dv_length)
    curves, lines = {}, []
    for source in args.sources:
        start = time.perf_counter()
        images = target_images(scene, sets, source, args)
        made = time.perf_counter() - start
        targets = [Target(image, camera=0, lights=lights)
                   for image, lights in zip(images, sets)]
        for config in args.configs:
            bump.data = mi.TensorXf(truth)
            tracker = ErrorTracker("objects.0.bump", truth.shape, args.eval_every,
                                   lambda value: errors(value, truth, seen, scale, du_length,
                                                        dv_length))
            reset_peak_rss()
            settings = {"init": 0.0, **CONFIGS[config]}
            result = fit(scene, targets, params=["objects.0.bump"], iterations=args.iterations,
                         lr=args.lr, spp=args.spp, callback=tracker,
                         log_interval=args.eval_every, **settings)
            rss = peak_rss_mib()
            rows = curves[(source, config)] = tracker.rows
            per_iteration = (result.wall_times[-1] - result.wall_times[0]) / max(
                result.iterations - 1, 1)
            lines.append(f"| {name} | {source} ({made:.0f} s) | {CONFIG_NAMES[config]} | "
                         f"{flat_rms:.3g} / {flat_angle:.2f} | {rows[-1][2]:.3g} | "
                         f"{rows[-1][3]:.2f} | {min(r[3] for r in rows):.2f} | "
                         f"{best_drop(rows, 3, higher_is_better=False):.2f} | "
                         f"{rows[-1][1]:.1f} | {per_iteration:.3f} | {rss:.0f} |")
    bump.data = mi.TensorXf(truth)
    return curves, lines


# ------------------------------------------------------------------------------------------
#  The peer: Mitsuba prb with the bumpmap texture as the parameter
# ------------------------------------------------------------------------------------------

def peer_mitsuba_scene(scene):
    """The Mitsuba scene of ``scene`` (one part: lights only) with prb, its parameters, the
    bumpmap texture key and the light position key."""
    from diffenv.reference import scene_parts
    parts = scene_parts(scene, scene.cameras[0].sensor_dict(1))
    assert len(parts) == 1, len(parts)
    description = dict(parts[0])
    description["integrator"] = {"type": "prb", "max_depth": 2}
    mscene = mi.load_dict(description)
    params = mi.traverse(mscene)
    key = next(k for k in params.keys() if k.endswith("nested_texture.data"))
    light = next(k for k in params.keys() if k.endswith(".position"))
    return mscene, params, key, light


def _prb_target_loss(mscene, params, target, seed, weight, spp=1):
    """prb's loss of one target, back-propagated (mi.render's body, Mitsuba 3.9
    python/util.py, without its checks of the seed values, which cannot run frozen). The
    light is moved outside: a frozen function replays its kernels, not Python's updates of
    the scene."""
    from mitsuba.python.util import _RenderOp
    image = dr.custom(_RenderOp, mscene, mscene.sensors()[0], dict(params), params,
                      mscene.integrator(), (seed, seed + 1), (spp, spp))
    loss = dr.mean(dr.square(image - target), axis=None) * weight
    dr.backward(loss)
    return loss


def prb_peer_fit(scene, images, sets, truth, score, args, frozen: bool):
    """Mitsuba prb fit of the bumpmap texture (mi.ad.Adam, lr and betas as diffenv's, spp 1,
    seeds advanced every iteration); returns tracker rows (iteration, time, *score)."""
    mscene, params, key, light = peer_mitsuba_scene(scene)
    opt = mi.ad.Adam(lr=args.peer_lr, beta_1=0.9, beta_2=0.999)
    opt[key] = mi.TensorXf(np.zeros(truth.shape + (1,), np.float32))
    params.update(opt)
    targets = [mi.TensorXf(image) for image in images]
    positions = [mi.Point3f(*lights[0].position) for lights in sets]
    step = dr.freeze(_prb_target_loss) if frozen else _prb_target_loss
    # The start, as diffenv's callback reports it (iteration 0; prb's set-up is not timed).
    rows = [(0, 0.0) + tuple(score(np.zeros(truth.shape, np.float32)))]
    own, start = 0.0, time.perf_counter()
    for iteration in range(args.peer_iterations):
        for index, (position, target) in enumerate(zip(positions, targets)):
            params[light] = position
            params.update()
            seed = 2 * (len(sets) * iteration + index)
            step(mscene, params, target, dr.opaque(mi.UInt32, seed) if frozen else
                 mi.UInt32(seed), 1.0 / len(targets), args.peer_spp)
        opt.step()
        params.update(opt)
        done = iteration + 1
        if done % args.eval_every == 0 or done == 1:
            dr.sync_thread()
            tick = time.perf_counter()
            value = np.asarray(opt[key].numpy()).reshape(truth.shape)
            scores = score(value)
            own += time.perf_counter() - tick
            rows.append((done, time.perf_counter() - start - own) + tuple(scores))
    del mscene, params, opt
    return rows


#: diffenv's runs of the peer study: (label, configuration, share of prb's iterations, init);
#: init "targets" is photometric stereo (diffenv.fit.photometric), timed as part of the fit.
PEER_RUNS = (
    ("diffenv.fit, prb's settings", "former", 1.0, 0.0),
    ("diffenv.fit defaults", "defaults", 1.0, 0.0),
    ("diffenv.fit defaults, 1/4 of the iterations", "defaults", 0.25, 0.0),
    ("diffenv.fit defaults, 1/10 of the iterations", "defaults", 0.1, 0.0),
    ("diffenv.fit, prb's settings, init targets (photometric stereo)", "former", 1.0,
     "targets"),
    ("diffenv.fit defaults, init targets (photometric stereo)", "defaults", 1.0, "targets"),
    ("diffenv.fit defaults, init targets, 1/10 of the iterations", "defaults", 0.1,
     "targets"),
)


def peer_study(args) -> list[str]:
    """The orange's height map from the light sets: diffenv.fit against Mitsuba prb."""
    peer = argparse.Namespace(**{**vars(args), "resolution": args.peer_height,
                                 "size": args.peer_size, "bump_scale": args.peer_scale})
    scene, truth, scale, du_length, dv_length, sets, seen = scene_setup(orange_scene, peer)
    images = target_images(scene, sets, "mitsuba bumpmap", args)

    def score(value):
        return errors(value, truth, seen, scale, du_length, dv_length)
    curves, counts = {}, {}
    for name, frozen in (("Mitsuba prb, mi.render under dr.freeze", True),
                         ("Mitsuba prb, plain mi.render", False)):
        try:
            curves[name] = prb_peer_fit(scene, images, sets, truth, score, args, frozen)
            counts[name] = args.peer_iterations
        except RuntimeError as error:          # a frozen light update Mitsuba cannot record
            curves[name], counts[name] = None, f"failed: {str(error).splitlines()[0][:80]}"
    targets = [Target(image, camera=0, lights=lights) for image, lights in zip(images, sets)]
    bump = scene.objects[0].bump
    for label, config, share, init in PEER_RUNS:
        bump.data = mi.TensorXf(truth)
        counts[label] = max(1, int(round(share * args.peer_iterations)))
        tracker = ErrorTracker("objects.0.bump", truth.shape, args.eval_every, score)
        fit(scene, targets, params=["objects.0.bump"], iterations=counts[label],
            lr=args.peer_lr, init=init, spp=args.peer_spp, callback=tracker,
            log_interval=args.eval_every,
            **CONFIGS[config])
        curves[label] = tracker.rows
    quick = argparse.Namespace(**{**vars(args), "peer_iterations": 3, "eval_every": 3})
    check = max(abs(a - b) for a, b in zip(
        prb_peer_fit(scene, images, sets, truth, lambda v: tuple(v.ravel()[::97]), quick,
                     False)[-1][2:],
        prb_peer_fit(scene, images, sets, truth, lambda v: tuple(v.ravel()[::97]), quick,
                     True)[-1][2:]))
    flat = score(np.zeros_like(truth))[1]
    return peer_tables(curves, counts, args, truth.shape, len(sets), flat, check)


def peer_goal(curves) -> tuple:
    """The peer at its best: the lower final error of the prb runs (frozen, plain), the first
    time any of them reaches it, its best error and the first time any reaches that, and
    the prb rows whose total time the table divides by (the fastest finished run)."""
    runs = [rows for name, rows in curves.items() if name.startswith("Mitsuba") and rows]
    goal, best = min(rows[-1][3] for rows in runs), min(r[3] for rows in runs for r in rows)
    first = min(next((t for _, t, _, a in rows if a <= goal), math.inf) for rows in runs)
    first_best = min(next((t for _, t, _, a in rows if a <= best), math.inf) for rows in runs)
    return goal, first, best, first_best, min(runs, key=lambda rows: rows[-1][1])


def peer_tables(curves, counts, args, shape, lights, flat, check) -> list[str]:
    goal, first, best, first_best, reference = peer_goal(curves)
    lines = [f"The orange (a diffuse sphere with `dimples`, scale {args.peer_scale:g}), height "
             f"map {shape[0]}×{shape[1]}, {lights} point lights on a ring (elevation "
             f"{args.light_elevation}°), one camera at {args.peer_size}², targets by Mitsuba's "
             f"path tracer with `bumpmap` at {args.ref_spp} spp. Both tools: Adam lr "
             f"{args.peer_lr}, β = (0.9, 0.999), init flat (diffenv's *init targets* rows: "
             f"photometric stereo from the same targets, its time counted), spp "
             f"{args.peer_spp} per target and "
             f"iteration, L2. Mitsuba: prb (max_depth 2), the `bumpmap` BSDF's nested texture "
             f"`data` as the parameter, one point light moved to each target's position. Goal "
             f"(the peer at its best): the lower final mean normal error of the two prb runs, "
             f"{goal:.3f}°, which one of them first reaches at {first:.2f} s; a second goal is "
             f"prb's best error, {best:.3f}°, first reached at {first_best:.2f} s (the flat "
             f"start's error: {flat:.3f}°). Frozen and plain prb agree to {check:.1e} in the "
             f"heights after 3 iterations.",
             "", "| method | iterations | start: normal error (°) / time (s) | final normal "
             "error (°) | best (°) | rise after best (°) | height RMS | total time (s) | "
             "s / iteration | time to the goal (s) | prb's first time / this | prb's total "
             "time / this | time to prb's best (s) | prb's time to its best / this |",
             "|---" * 14 + "|"]
    for name, rows in curves.items():
        if rows is None:
            lines.append(f"| {name} | {counts[name]} |" + " |" * 12)
            continue
        reach = next((t for _, t, _, a in rows if a <= goal), math.nan)
        reach_best = next((t for _, t, _, a in rows if a <= best), math.nan)
        lines.append(f"| {name} | {counts[name]} | {rows[0][3]:.3f} / {rows[0][1]:.2f} | "
                     f"{rows[-1][3]:.3f} | {min(r[3] for r in rows):.3f} | "
                     f"{best_drop(rows, 3, higher_is_better=False):.3f} | {rows[-1][2]:.3g} | "
                     f"{rows[-1][1]:.1f} | {rows[-1][1] / counts[name]:.3f} | {reach:.2f} | "
                     f"{first / reach:.1f}× | {reference[-1][1] / reach:.1f}× | "
                     f"{reach_best:.2f} | {first_best / reach_best:.1f}× |")
    return lines


def _arguments(argv):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--resolution", type=int, default=16)
    parser.add_argument("--size", type=int, default=48)
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--angles", type=float, nargs="+", default=[-40, -15, 15, 40])
    parser.add_argument("--lights", type=int, default=None,
                        help="a ring of this many lights instead of --angles")
    parser.add_argument("--light-elevation", type=float, default=45.0, help="degrees")
    parser.add_argument("--light-distance", type=float, default=2.5)
    parser.add_argument("--ref-spp", type=int, default=64)
    parser.add_argument("--spp", type=int, default=4)
    parser.add_argument("--lr", type=float, default=0.02)
    parser.add_argument("--eval-every", type=int, default=10)
    parser.add_argument("--no-orange", action="store_true")
    parser.add_argument("--sources", nargs="+", default=list(SOURCES), choices=SOURCES)
    parser.add_argument("--configs", nargs="+", default=["defaults"], choices=list(CONFIGS))
    parser.add_argument("--peer", action="store_true", help="run the prb peer study")
    parser.add_argument("--peer-height", type=int, default=128)
    parser.add_argument("--peer-size", type=int, default=256)
    parser.add_argument("--peer-iterations", type=int, default=300)
    parser.add_argument("--peer-lr", type=float, default=0.02)
    parser.add_argument("--peer-scale", type=float, default=0.01,
                        help="bump scale (height amplitude) of the peer's orange")
    parser.add_argument("--peer-spp", type=int, default=1,
                        help="spp per target and iteration of both tools in the peer study")
    parser.add_argument("--no-recovery", action="store_true", help="only the peer study")
    parser.add_argument("-o", "--output", default=str(RESULTS))
    return parser.parse_args(argv)


def main(argv=None) -> int:
    args = _arguments(argv)
    os.makedirs(args.output, exist_ok=True)
    header = provenance("fit_bump", sys.argv[1:] if argv is None else argv)
    lighting = f"{args.lights} lights on a ring (elevation {args.light_elevation}°)" \
        if args.lights else f"light angles {args.angles}"
    if args.peer:
        write_text(os.path.join(args.output, "fit_bump_peer.md"),
                   "# diffenv.fit vs Mitsuba prb (bumpmap texture)\n\n" + header +
                   "\n".join(peer_study(args)) + "\n")
    if args.no_recovery:
        return 0
    suffix = "" if args.resolution == 16 else f"_{args.resolution}"
    scenes = [("quad", quad_scene)] + ([] if args.no_orange else [("orange", orange_scene)])
    all_curves, lines = {}, []
    for name, builder in scenes:
        curves, scene_lines = run_scene(name, builder, args)
        lines += scene_lines
        all_curves.update({(name,) + key: rows for key, rows in curves.items()})

    text = ["# Height-map recovery under point lights", "", header +
            f"Height maps {args.resolution}² (orange {args.resolution}×{2 * args.resolution}), "
            f"images {args.size}², {lighting}, {args.iterations} iterations, lr {args.lr}, "
            f"{args.spp} spp, init flat (the photometric configuration: `init=\"targets\"`); "
            f"Mitsuba targets at {args.ref_spp} spp (their render time in brackets, not "
            f"counted).", "",
            "| scene | targets | configuration | flat start: height RMS / normal error (°) | "
            "height RMS (up to a constant) | normal error (°) | best normal error (°) | "
            "rise after best (°) | wall time (s) | s / iteration | peak RSS (MiB) |",
            "|---" * 11 + "|"] + lines
    text += ["", "Error against iterations and wall time:", "",
             "| scene | targets | configuration | iteration | wall time (s) | height RMS | "
             "normal error (°) |", "|---|---|---|---|---|---|---|"]
    for (name, source, config), rows in all_curves.items():
        text += [f"| {name} | {source} | {config} | {i} | {t:.2f} | {h:.3g} | {a:.2f} |"
                 for i, t, h, a in rows]
    write_text(os.path.join(args.output, f"fit_bump{suffix}.md"), "\n".join(text) + "\n")

    save_curves(os.path.join(args.output, f"fit_bump{suffix}.png"),
                {", ".join(key): rows for key, rows in all_curves.items()},
                (3, "mean normal angular error (°)"), (2, "height RMS, up to a constant"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
