"""Prefiltered environment lighting against Mitsuba's path tracer (issue 7).

    python -m experiments.prefiltered [--size 64] [--budget 256] [--reference-spp 1024]
        [--fit-iterations 60] [--no-fit] [-o experiments/results]

1. Comparison (``prefiltered.md``, ``prefiltered.png``): :func:`diffenv.compare.compare` on the
   glossy seed spheres (scenes/glossy_sphere_a005/_a02/_a05.toml, GGX α = 0.05, 0.2, 0.5) and the
   sky-lit orange (scenes/orange_sky.toml), at ``--size``² pixels. diffenv's error is its *bias*
   (split-sum for the spheres, order-2 SH truncation for the orange: more spp only removes
   pixel aliasing); Mitsuba's error falls with spp. Reported per scene: diffenv's relative MSE
   at 16 spp, Mitsuba's at every spp, the equal-error speed-up (Mitsuba's time to reach
   diffenv's error over diffenv's warm time: the prefiltered maps are cached after the first
   call, whose time — prefilter included — is listed too, with the speed-up it would give),
   and the spp at which Mitsuba becomes *better* than diffenv. **Visibility criterion:** the
   split-sum bias is called visible at a roughness when diffenv's relMSE exceeds Mitsuba's
   relMSE at 64 spp (a 64-spp path-traced image is a usual "clean preview").
2. Fit (``prefiltered_fit.md``, ``prefiltered_fit.png``): recover a 6×N² cube map
   (:func:`diffenv.fit.fit`, log radiance, constant start) from Mitsuba renders of a mirror
   sphere and of the α = 0.2 glossy sphere (3 views, the same smooth sky), error (PSNR over the
   texels the views see, :func:`diffenv.fit.texel_coverage`) against wall time, side by side.

All outputs are written atomically.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

import diffenv  # noqa: F401  (sets the variant)
import numpy as np

from diffenv import procedural
from diffenv.compare import compare
from diffenv.fit import fit, texel_coverage
from diffenv.io import atomic_path, atomic_write
from diffenv.maps import CubeMap
from diffenv.reference import reference
from diffenv.scene import Camera, Material, Scene, SceneObject, load_scene

ROOT = Path(__file__).resolve().parent.parent
RESULTS = Path(__file__).resolve().parent / "results"
SCENES = (("glossy_sphere_a005", 0.05), ("glossy_sphere_a02", 0.2), ("glossy_sphere_a05", 0.5),
          ("orange_sky", None))
#: Mitsuba spp at which "the bias is visible" is judged (module docstring).
VISIBLE_SPP = 64
#: One view: diffenv.fit sums the views' losses before one backward pass, and the prefilter's
#: custom op (maps/prefilter.py) returns wrong texel gradients when the texels already feed an
#: AD expression recorded before it (a second view's prefilter after the first view's lookups;
#: reported). With one view the prefilter is the first use of the texels.
FIT_ORIGINS = ((0, 0, 4),)


# ------------------------------------------------------------------------------------------
#  1. Comparison
# ------------------------------------------------------------------------------------------

def run_compare(size: int, budget: int, reference_spp: int, repeats: int, out: Path) -> list:
    rows = []
    for name, alpha in SCENES:
        scene = load_scene(ROOT / "scenes" / f"{name}.toml")
        for cam in scene.cameras:
            cam.width = cam.height = size
        result = compare(scene, out_dir=None, diffenv_spp=(16,), mitsuba_budget=budget,
                         reference_spp=reference_spp, repeats=repeats, name=name)
        ours = next(m for m in result.measurements if m.renderer == "diffenv")
        curve = sorted((m for m in result.measurements if m.renderer == "mitsuba"),
                       key=lambda m: m.spp)
        speed = result.speedups[0]
        first_speedup = speed["mitsuba_time"] / ours.first_s
        at_visible = next((m for m in curve if m.spp == VISIBLE_SPP), curve[-1])
        better = next((m.spp for m in curve if m.relmse < ours.relmse), None)
        rows.append({"scene": name, "alpha": alpha, "diffenv": ours, "curve": curve,
                     "speedup": speed, "first_speedup": first_speedup,
                     "visible": ours.relmse > at_visible.relmse, "mitsuba_better_at": better,
                     "at_visible": at_visible})
    return rows


def compare_markdown(rows: list, size: int, reference_spp: int) -> str:
    spps = [m.spp for m in rows[0]["curve"]]
    lines = [f"# Prefiltered lighting vs Mitsuba `path` ({size}×{size}, reference "
             f"{reference_spp} spp, relative MSE)", "",
             "diffenv at 16 spp (its error is its bias); Mitsuba at each spp. Bias *visible* = "
             f"diffenv's relMSE > Mitsuba's at {VISIBLE_SPP} spp.", "",
             "| scene | α | diffenv relMSE | diffenv PSNR | " +
             " | ".join(f"Mitsuba {s} spp" for s in spps) + " |",
             "|---|---:|---:|---:|" + "---:|" * len(spps)]
    for r in rows:
        alpha = "SH" if r["alpha"] is None else f"{r['alpha']:g}"
        lines.append(f"| {r['scene']} | {alpha} | {r['diffenv'].relmse:.3g} | "
                     f"{r['diffenv'].psnr:.1f} | " +
                     " | ".join(f"{m.relmse:.3g}" for m in r["curve"]) + " |")
    lines += ["", "| scene | α | diffenv warm (s) | first call (s, prefilter incl.) | "
              "Mitsuba time to equal error (s) | speed-up (warm) | speed-up (first call) | "
              "how | Mitsuba better from spp | bias visible |",
              "|---|---:|---:|---:|---:|---:|---:|---|---:|---|"]
    for r in rows:
        s, m = r["speedup"], r["diffenv"]
        alpha = "SH" if r["alpha"] is None else f"{r['alpha']:g}"
        lines.append(f"| {r['scene']} | {alpha} | {m.time_s:.4f} | {m.first_s:.3f} | "
                     f"{s['mitsuba_time']:.4g} | {s['speedup']:.3g}× | "
                     f"{r['first_speedup']:.3g}× | {s['kind']} | "
                     f"{r['mitsuba_better_at'] or '> budget'} | "
                     f"{'yes' if r['visible'] else 'no'} |")
    glossy = [r for r in rows if r["alpha"] is not None]
    visible = [r["alpha"] for r in glossy if r["visible"]]
    measured = ", ".join(f"{r['alpha']:g}" for r in glossy)
    lines += ["", "Roughness at which the split-sum bias becomes visible: " +
              (f"α = {min(visible):g} (of {measured})" if visible
               else f"none of the measured roughnesses ({measured})") +
              f" (criterion: relMSE above Mitsuba's at {VISIBLE_SPP} spp)."]
    return "\n".join(lines) + "\n"


def plot_compare(rows: list, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for k, r in enumerate(rows):
        color = f"C{k}"
        label = r["scene"]
        ax.plot([m.time_s for m in r["curve"]], [m.relmse for m in r["curve"]], "o-",
                color=color, label=f"Mitsuba, {label}")
        ax.plot([r["diffenv"].time_s], [r["diffenv"].relmse], "s", color=color, ms=9,
                label=f"diffenv, {label}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("warm render time (s)")
    ax.set_ylabel("relative MSE")
    ax.set_title("prefiltered environment lighting vs path tracing")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as temp:
        fig.savefig(temp, dpi=120, format="png")
    plt.close(fig)


# ------------------------------------------------------------------------------------------
#  2. Fit: a cube map from a mirror sphere and from a glossy sphere
# ------------------------------------------------------------------------------------------

def _truth_cube(resolution: int) -> CubeMap:
    radiance = procedural.environment("sky", sun_radiance=[20.0, 19.0, 17.0],
                                      sun_angular_radius=8.0, sun_direction=[0.45, 0.55, 0.7])
    return procedural.bake(CubeMap, (6, resolution, resolution, 3), radiance)


def truth_shape(truth: CubeMap) -> tuple:
    return tuple(truth.data.shape)


def _psnr(fitted: np.ndarray, truth: np.ndarray, seen: np.ndarray) -> float:
    error = (fitted - truth)[seen]
    mse = float(np.mean(np.square(error)))
    peak = float(truth[seen].max())
    return 10 * math.log10(peak * peak / mse) if mse > 0 else math.inf


def run_fit(material: Material, resolution: int, size: int, iterations: int,
            ref_spp: int) -> dict:
    truth = _truth_cube(resolution)
    cameras = [Camera(origin=o, fov=40.0, width=size, height=size) for o in FIT_ORIGINS]
    scene = Scene(cameras, [SceneObject("sphere", material)], environment=truth)
    scene.reference.envmap_height = 4 * resolution
    targets = [np.asarray(reference(scene, spp=ref_spp, camera=k)) for k in range(len(cameras))]
    # The texels a *mirror* sphere sees from these views: the same texel set for both fits.
    mirror = Scene(cameras, [SceneObject("sphere", Material("mirror"))], environment=truth)
    seen = np.asarray(texel_coverage(mirror, "environment"))
    seen = np.broadcast_to(seen.reshape(seen.shape[:4] if seen.ndim >= 4 else
                                        seen.shape + (1,)), truth_shape(truth))
    truth_data = np.asarray(truth.data)
    scene.environment = CubeMap(np.full(truth_data.shape, 0.5, np.float32))
    history = {"iteration": [], "time": [], "psnr": []}
    excluded = [0.0]

    def callback(progress):
        if progress.iteration % 5 and progress.iteration != iterations:
            return
        start = time.perf_counter()
        fitted = np.asarray(progress.params["environment"])
        history["iteration"].append(progress.iteration)
        history["time"].append(progress.elapsed - excluded[0])
        history["psnr"].append(_psnr(fitted, truth_data, seen))
        excluded[0] += time.perf_counter() - start

    fit(scene, targets, params=["environment"], iterations=iterations, lr=0.05, spp=1,
        init=0.5, callback=callback, checkpoint_interval=None, comparison=False)
    return history


def fit_markdown(results: dict, resolution: int, size: int, iterations: int) -> str:
    lines = [f"# Cube-map recovery: mirror sphere vs glossy sphere (α = 0.2)", "",
             f"6×{resolution}² cube map, {len(FIT_ORIGINS)} view(s) of {size}² pixels, Mitsuba "
             f"targets, diffenv.fit (log radiance, lr 0.05, spp 1, {iterations} iterations). "
             "PSNR over the texels the views see (peak = the truth's max there).", "",
             "| object | final PSNR (dB) | best PSNR (dB) | wall time (s) | s / iteration |",
             "|---|---:|---:|---:|---:|"]
    for name, h in results.items():
        lines.append(f"| {name} | {h['psnr'][-1]:.2f} | {max(h['psnr']):.2f} | "
                     f"{h['time'][-1]:.1f} | {h['time'][-1] / max(h['iteration'][-1], 1):.3f} |")
    (name_a, a), (name_b, b) = list(results.items())[:2]
    lines += ["", f"Final PSNR difference ({name_b} − {name_a}): "
              f"{b['psnr'][-1] - a['psnr'][-1]:+.2f} dB; time per iteration ratio "
              f"{(b['time'][-1] / b['iteration'][-1]) / (a['time'][-1] / a['iteration'][-1]):.2f}× "
              "(the glossy fit pays the prefilter's forward and adjoint quadrature every "
              "iteration, and sees the environment only through the GGX low-pass)."]
    return "\n".join(lines) + "\n"


def plot_fit(results: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, h in results.items():
        ax.plot(h["time"], h["psnr"], "o-", ms=3, label=name)
    ax.set_xlabel("wall time (s, PSNR evaluation excluded)")
    ax.set_ylabel("PSNR of the seen texels (dB)")
    ax.set_title("environment recovery: mirror vs glossy sphere")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    with atomic_path(path) as temp:
        fig.savefig(temp, dpi=120, format="png")
    plt.close(fig)


# ------------------------------------------------------------------------------------------
#  Entry point
# ------------------------------------------------------------------------------------------

def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.prefiltered",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--size", type=int, default=64, help="image width and height")
    parser.add_argument("--budget", type=int, default=256, help="largest Mitsuba spp")
    parser.add_argument("--reference-spp", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--fit-resolution", type=int, default=8)
    parser.add_argument("--fit-size", type=int, default=32)
    parser.add_argument("--fit-iterations", type=int, default=60)
    parser.add_argument("--fit-ref-spp", type=int, default=64)
    parser.add_argument("--no-fit", action="store_true")
    parser.add_argument("-o", "--out", default=str(RESULTS))
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    rows = run_compare(args.size, args.budget, args.reference_spp, args.repeats, out)
    text = compare_markdown(rows, args.size, args.reference_spp)
    with atomic_write(out / "prefiltered.md") as stream:
        stream.write(text)
    plot_compare(rows, out / "prefiltered.png")
    print(text)

    if not args.no_fit:
        results = {}
        for name, material in (("mirror sphere", Material("mirror")),
                               ("glossy sphere (α = 0.2)",
                                Material("rough_mirror", alpha=0.2, color=(1.0, 1.0, 1.0)))):
            results[name] = run_fit(material, args.fit_resolution, args.fit_size,
                                    args.fit_iterations, args.fit_ref_spp)
        text = fit_markdown(results, args.fit_resolution, args.fit_size, args.fit_iterations)
        with atomic_write(out / "prefiltered_fit.md") as stream:
            stream.write(text)
        plot_fit(results, out / "prefiltered_fit.png")
        print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
