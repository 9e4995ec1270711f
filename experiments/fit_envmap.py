"""Recover an environment map from images of a mirror sphere (diffenv.fit), against Mitsuba's prb.

    python -m experiments.fit_envmap [--resolution 16] [--size 48] [--iterations 80]
        [--views 1 3 6] [--ref-spp 64] [--lr 0.05] [--no-peer] [--no-stiff] [-o experiments/results]

Bigger runs: ``--resolution 32`` or ``64`` (6×32², 6×64² cube maps), ``--size 128``,
``--iterations 400``, ``--ref-spp 512``.

Three studies, all written atomically to the output folder:

1. Cube-map recovery (``fit_envmap.md``, ``fit_envmap.png``, ``fit_envmap_error_K<k>.png``):
   the truth is a baked procedural checker environment (6×N² cube map); K = 1, 3, 6 cameras at
   distance 4 look at a unit mirror sphere from ±z, ±x, ±y. Targets by Mitsuba's ``path``
   integrator (:func:`diffenv.reference.reference`, the cube map handed over as a lat-long
   map of 4N rows) and, as a control, by diffenv itself (16 spp). The fit starts from a
   constant 0.5 (log radiance). Error: PSNR (peak = the truth's max) over the texels the K views
   see (:func:`diffenv.fit.texel_coverage`), against iterations and wall time (the time spent
   computing the PSNR is excluded); the error image is |fit − truth| as a cross.
2. The peer (``fit_envmap_peer.md``, ``fit_envmap_peer.png``): the same recovery for a lat-long
   map (N × 2N, so both tools fit the same texels) from the same Mitsuba targets, once with
   diffenv.fit (linear parameterisation, clamped ≥ 0) and once with Mitsuba's ``prb``
   integrator and the ``envmap`` emitter's ``data`` as the parameter (mi.ad.Adam = dr.opt.Adam,
   same lr and betas, clamped ≥ 0, seed/seed_grad advanced each iteration). Mitsuba 3.9 stores
   ``data`` as (H, W + 2, 3) with halo columns (conventions.md §3.1): the error is measured on
   the real columns 1..W. Both curves in one plot; the table gives the time each needs to reach
   the same PSNR (the worse of the two final PSNRs).
3. Stiff cases (``fit_envmap_stiff.md``, ``fit_envmap_stiff.png``): a sky with a sun 1e4 and 1e6
   times brighter than the sky, fitted with log and linear parameterisations at lr 0.05 and
   1.0; reports whether any parameter became non-finite (never: gradient guard, projection and
   log parameterisation, see diffenv/fit.py), the non-finite gradient entries the guard
   replaced, and the PSNR of texels seen only at grazing angles (rim of the sphere: texels
   seen by < 5 % as many samples as the best-seen one).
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
from diffenv.fit import fit, texel_coverage
from diffenv.io import atomic_path, atomic_write, write_image
from diffenv.maps import CubeMap, LatLongMap
from diffenv.reference import reference
from diffenv.render import render
from diffenv.scene import Camera, scene_from_dict

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")

#: Camera positions (distance 4 from the sphere), in the order views are added.
CAMERA_ORIGINS = ((0, 0, 4), (4, 0, 0), (0, 0, -4), (-4, 0, 0), (0, 4, 0.001), (0, -4, 0.001))


def mirror_scene(environment, views: int, size: int, envmap_height: int):
    scene = scene_from_dict({"camera": {"origin": [0, 0, 4], "fov": 40, "width": size,
                                        "height": size},
                             "objects": [{"shape": "sphere", "material": "mirror"}]})
    scene.cameras = [Camera(origin=o, fov=40.0, width=size, height=size)
                     for o in CAMERA_ORIGINS[:views]]
    scene.environment = environment
    scene.reference.envmap_height = envmap_height
    return scene


def psnr(fitted: np.ndarray, truth: np.ndarray, seen: np.ndarray) -> float:
    """PSNR (dB) over the seen texels, peak = the truth's maximum there."""
    error = (fitted - truth)[seen]
    mse = float(np.mean(np.square(error)))
    peak = float(truth[seen].max())
    return 10 * math.log10(peak * peak / mse) if mse > 0 else math.inf


class ErrorTracker:
    """A fit callback recording (iteration, wall time without its own cost, PSNR)."""

    def __init__(self, name, truth, seen, every):
        self.name, self.truth, self.seen, self.every = name, truth, seen, every
        self.rows, self.own_time = [], 0.0

    def __call__(self, progress):
        if progress.iteration % self.every and progress.iteration != 1:
            return
        start = time.perf_counter()
        value = np.asarray(progress.params[self.name].numpy()).reshape(self.truth.shape)
        score = psnr(value, self.truth, self.seen)
        self.own_time += time.perf_counter() - start
        self.rows.append((progress.iteration, progress.elapsed - self.own_time, score))


def save_plot(path, draw):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    draw(axes)
    for axis in axes:
        axis.grid(True, alpha=0.3)
    fig.tight_layout()
    with atomic_path(path) as temp:
        fig.savefig(temp, dpi=100, format="png")
    plt.close(fig)


def write_text(path, text):
    with atomic_write(path) as stream:
        stream.write(text)


# ------------------------------------------------------------------------------------------
#  1. Cube-map recovery from K views
# ------------------------------------------------------------------------------------------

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
            tracker = ErrorTracker("environment", truth, seen, args.eval_every)
            result = fit(scene, images, iterations=args.iterations, lr=args.lr, init=0.5,
                         seed=views, callback=tracker, log_interval=args.eval_every)
            curves[(views, source)] = tracker.rows
            lines.append(f"| {views} | {source} | {int(seen.sum())} / {seen.size} | "
                         f"{tracker.rows[0][2]:.2f} | {tracker.rows[-1][2]:.2f} | "
                         f"{result.iterations} | {result.wall_times[-1]:.2f} |")
            if source == "mitsuba":
                fitted = np.asarray(result.params["environment"].numpy()).reshape(truth.shape)
                error = np.abs(fitted - truth) * seen[..., None]
                write_image(os.path.join(out, f"fit_envmap_error_K{views}.png"),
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

    save_plot(os.path.join(out, "fit_envmap.png"), draw)
    table_rows = ["", "PSNR (dB) against iterations / wall time (Mitsuba targets):", "",
                  "| K | iteration | wall time (s) | PSNR (dB) |", "|---|---|---|---|"]
    for (views, source), rows in curves.items():
        if source == "mitsuba":
            table_rows += [f"| {views} | {i} | {t:.2f} | {p:.2f} |" for i, t, p in rows]
    return lines + table_rows


# ------------------------------------------------------------------------------------------
#  2. The peer: Mitsuba prb with the envmap's data as the parameter
# ------------------------------------------------------------------------------------------

def mitsuba_peer_fit(scene, images, truth, seen, args):
    """Mitsuba prb fit of envmap.data (halo layout (H, W + 2, 3)); returns tracker rows."""
    from diffenv.reference import envmap_dict
    height, width = truth.shape[:2]
    description = {"type": "scene", "integrator": {"type": "prb", "max_depth": 3},
                   "sphere": {"type": "sphere", "bsdf": {"type": "conductor", "material": "none"}},
                   "emitter": envmap_dict((height, width, 3), 1.0, None)}
    for index, camera in enumerate(scene.cameras):
        description[f"sensor_{index}"] = camera.sensor_dict(1)
    mscene = mi.load_dict(description)
    params = mi.traverse(mscene)
    key = "emitter.data"
    assert tuple(params[key].shape) == (height, width + 2, 3), params[key].shape
    opt = mi.ad.Adam(lr=args.lr)
    opt[key] = mi.TensorXf(np.full((height, width + 2, 3), 0.5, np.float32))
    params.update(opt)
    targets = [mi.TensorXf(image) for image in images]
    rows, own, start = [], 0.0, time.perf_counter()
    for iteration in range(args.iterations):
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
    return rows


def peer_study(args, out):
    height = args.resolution
    truth_map = procedural.bake(LatLongMap, (height, 2 * height, 3),
                                procedural.environment("checker", squares=4))
    truth = np.asarray(truth_map.data.numpy()).reshape(truth_map.shape)
    views = max(args.views)
    scene = mirror_scene(LatLongMap(truth), views, args.size, height)
    seen = texel_coverage(scene, spp=4)
    images = [np.asarray(reference(scene, spp=args.ref_spp, camera=c)) for c in range(views)]
    scene.environment = LatLongMap(truth)
    tracker = ErrorTracker("environment", truth, seen, args.eval_every)
    fit(scene, images, iterations=args.iterations, lr=args.lr, init=0.5,
        parameterization="linear", callback=tracker, log_interval=args.eval_every)
    curves = {"diffenv.fit": tracker.rows,
              "Mitsuba prb": mitsuba_peer_fit(scene, images, truth, seen, args)}
    goal = min(rows[-1][2] for rows in curves.values())
    lines = [f"Lat-long {height}×{2 * height}, K = {views} views, {args.iterations} iterations, "
             f"lr {args.lr}, targets: Mitsuba path tracer at {args.ref_spp} spp.", "",
             f"| method | final PSNR (dB) | total time (s) | time to reach {goal:.2f} dB (s) |",
             "|---|---|---|---|"]
    for name, rows in curves.items():
        reach = next((t for _, t, p in rows if p >= goal), math.nan)
        lines.append(f"| {name} | {rows[-1][2]:.2f} | {rows[-1][1]:.2f} | {reach:.2f} |")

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
            axis.legend()

    save_plot(os.path.join(out, "fit_envmap_peer.png"), draw)
    return lines


# ------------------------------------------------------------------------------------------
#  3. Stiff cases
# ------------------------------------------------------------------------------------------

def stiff_study(args, out):
    height = 16
    lines = ["| sun / sky | parameterization | lr | non-finite params | guarded grad entries | "
             "final loss | PSNR seen (dB) | PSNR grazing-only (dB) |", "|---|---|---|---|---|---|---|---|"]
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
    parser.add_argument("--resolution", type=int, default=16, help="cube face N (lat-long N×2N)")
    parser.add_argument("--size", type=int, default=48, help="image width = height")
    parser.add_argument("--iterations", type=int, default=80)
    parser.add_argument("--stiff-iterations", type=int, default=40)
    parser.add_argument("--views", type=int, nargs="+", default=[1, 3, 6])
    parser.add_argument("--ref-spp", type=int, default=64)
    parser.add_argument("--lr", type=float, default=0.05)
    parser.add_argument("--eval-every", type=int, default=5)
    parser.add_argument("--no-recovery", action="store_true")
    parser.add_argument("--no-peer", action="store_true")
    parser.add_argument("--no-stiff", action="store_true")
    parser.add_argument("-o", "--output", default=RESULTS)
    args = parser.parse_args(argv)
    os.makedirs(args.output, exist_ok=True)
    shown = sys.argv[1:] if argv is None else argv
    header = (f"Command: `python -m experiments.fit_envmap {' '.join(shown)}`  \n"
              f"Variant {mi.variant()}, Mitsuba {mi.__version__}, Dr.Jit {dr.__version__}, "
              f"{os.cpu_count()} CPU threads visible.\n\n")
    if not args.no_recovery:
        lines = recovery_study(args, args.output)
        write_text(os.path.join(args.output, "fit_envmap.md"),
                   "# Cube-map recovery from K mirror-sphere views\n\n" + header +
                   f"Cube map 6×{args.resolution}², images {args.size}², {args.iterations} "
                   f"iterations, lr {args.lr}, log radiance, init 0.5.\n\n" + "\n".join(lines) +
                   "\n")
    if not args.no_peer:
        lines = peer_study(args, args.output)
        write_text(os.path.join(args.output, "fit_envmap_peer.md"),
                   "# diffenv.fit vs Mitsuba prb (envmap data)\n\n" + header + "\n".join(lines)
                   + "\n")
    if not args.no_stiff:
        lines = stiff_study(args, args.output)
        write_text(os.path.join(args.output, "fit_envmap_stiff.md"),
                   "# Stiff cases: bright suns, high learning rates\n\n" + header +
                   "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
