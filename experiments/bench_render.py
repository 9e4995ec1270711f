"""Render times of every seed scene at 256² and 512², spp 1 and 16 (issue 3's closing note).

For each (scene, size, spp): the *first call* (tracing, kernel compilation and the run, after
Dr.Jit's in-memory kernel cache is flushed; the table says whether the shading kernel came from
Dr.Jit's on-disk cache instead of a fresh compilation) and the *warm* time (median of >= 3
further calls that hit the in-memory kernel cache). Every timed call ends in ``dr.eval`` + ``dr.sync_thread`` so
the time covers the whole render. Writes experiments/results/bench_render.md atomically.

Run: ``python -m experiments.bench_render [--repeats 3] [--backend llvm|cuda]``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import diffenv
import drjit as dr
import mitsuba as mi   # noqa: F401  (variant set by diffenv)

from diffenv.io import atomic_write
from diffenv.render import render
from diffenv.scene import load_scene

ROOT = Path(__file__).resolve().parent.parent
SCENES = ("room_cube", "mirror_sphere", "glass_sphere", "bump_quad", "orange", "sphere_map")
SIZES = (256, 512)
SPPS = (1, 16)
RESULT = ROOT / "experiments" / "results" / "bench_render.md"


def _timed(scene, spp: int) -> float:
    start = time.perf_counter()
    image = render(scene, spp=spp)
    dr.eval(image)
    dr.sync_thread()
    return time.perf_counter() - start


def run(repeats: int = 3) -> list[dict]:
    rows = []
    for name in SCENES:
        scene = load_scene(ROOT / "scenes" / f"{name}.toml")
        for size in SIZES:
            for camera in scene.cameras:
                camera.width = camera.height = size
            for spp in SPPS:
                # A new kernel for this (size, spp) — sizes are literals in the kernel — so
                # clearing the in-memory cache makes the first call pay tracing + compilation
                # (the on-disk cache may still serve it: flagged in the table).
                dr.flush_kernel_cache()
                with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
                    first = _timed(scene, spp)
                    history = dr.kernel_history([dr.KernelType.JIT])
                disk = any(k.get("cache_disk", False) for k in history)
                warm = statistics.median(_timed(scene, spp) for _ in range(repeats))
                rows.append({"scene": name, "size": size, "spp": spp, "first": first,
                             "warm": warm, "disk": disk})
                print(f"{name:14s} {size}² spp {spp:2d}: first {first:7.3f} s, "
                      f"warm {warm:7.3f} s", flush=True)
    return rows


def write_table(rows: list[dict], repeats: int) -> None:
    lines = [f"# Render times ({mi.variant()}, warm = median of {repeats} after the first "
             f"call; first = incl. tracing and kernel compilation, in-memory cache flushed)",
             "", "| scene | size | spp | first call (s) | warm (s) | kernel from disk cache |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r['scene']} | {r['size']}² | {r['spp']} | {r['first']:.3f} | "
              f"{r['warm']:.3f} | {'yes' if r['disk'] else 'no'} |" for r in rows]
    RESULT.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(RESULT) as stream:
        stream.write("\n".join(lines) + "\n")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="warm runs per case (>= 3)")
    parser.add_argument("--backend", choices=("llvm", "cuda"), default=None)
    args = parser.parse_args(argv)
    if args.repeats < 3:
        parser.error(f"--repeats must be >= 3, got {args.repeats}")
    if args.backend:
        diffenv.set_backend(args.backend)
    rows = run(args.repeats)
    write_table(rows, args.repeats)
    print(f"wrote {RESULT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
