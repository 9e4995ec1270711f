"""Lookup throughput of every environment map (linear and nearest filtering).

    python -m experiments.bench_lookup [--lookups 1048576] [--repeats 7] [-o experiments/results]

For each map: one wavefront of ``--lookups`` random unit directions (seeded), already evaluated
so that only the lookup kernel is timed. The first call (which compiles the kernel) is timed
apart; then the median of ``--repeats`` warm calls, each ending in ``dr.eval`` + ``dr.sync_thread``.
Also reported: Dr.Jit's own kernel execution time (kernel history, median) and the kernel's
operation count. Writes ``bench_lookup.md`` (a markdown table) atomically.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import diffenv
import drjit as dr
import mitsuba as mi
import numpy as np

from diffenv import CubeMap, CylinderMap, LatLongMap, SphereMap
from diffenv.io import atomic_write

RESULTS = os.path.join(os.path.dirname(__file__), "results")

#: Typical resolutions of each map type (about 1.5 M texels each).
MAPS = (
    ("CubeMap 6x256x256", CubeMap, (6, 256, 256, 3)),
    ("LatLongMap 512x1024", LatLongMap, (512, 1024, 3)),
    ("CylinderMap 512x1024", CylinderMap, (512, 1024, 3)),
    ("SphereMap 1024x1024", SphereMap, (1024, 1024, 3)),
)


def random_directions(count: int, seed: int) -> mi.Vector3f:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(3, count)).astype(np.float32)
    d /= np.linalg.norm(d, axis=0)
    directions = mi.Vector3f(d)
    dr.eval(directions)
    return directions


def time_lookup(env, directions, repeats: int) -> dict:
    def run():
        start = time.perf_counter()
        color = env.lookup(directions)
        dr.eval(color)
        dr.sync_thread()
        return time.perf_counter() - start

    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        dr.kernel_history_clear()
        first = run()
        warm = [run() for _ in range(repeats)]
        kernels = [k for k in dr.kernel_history([dr.KernelType.JIT])]
    # The first JIT kernel of each call is the lookup (inputs are evaluated beforehand).
    exec_ms = [k["execution_time"] for k in kernels[1:]]
    return {
        "first_s": first,
        "warm_s": statistics.median(warm),
        "kernel_ms": statistics.median(exec_ms) if exec_ms else float("nan"),
        "ops": kernels[0].get("operation_count", 0) if kernels else 0,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lookups", type=int, default=1 << 20)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("-o", "--out", default=RESULTS)
    args = parser.parse_args(argv)
    if args.lookups < 1 or args.repeats < 3:
        parser.error("--lookups must be >= 1 and --repeats >= 3")

    rng = np.random.default_rng(args.seed)
    directions = random_directions(args.lookups, args.seed)
    rows = []
    for name, cls, shape in MAPS:
        data = mi.TensorXf(rng.random(shape, dtype=np.float32))
        for filter in ("linear", "nearest"):
            env = cls(data, filter=filter)
            stats = time_lookup(env, directions, args.repeats)
            rows.append((name, filter, stats))
            print(f"{name:24s} {filter:8s} {args.lookups / stats['warm_s'] / 1e6:8.1f} M lookups/s "
                  f"(warm {stats['warm_s'] * 1e3:.1f} ms, first call {stats['first_s'] * 1e3:.0f} ms)")

    lines = [
        "# Environment-map lookup throughput",
        "",
        f"Command: `python -m experiments.bench_lookup --lookups {args.lookups} "
        f"--repeats {args.repeats}`  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, variant `{mi.variant()}`, "
        f"drjit {dr.__version__}, mitsuba {mi.__version__}. Random unit directions, one wavefront; "
        f"warm = median of {args.repeats} calls after a first (compiling) call.",
        "",
        "| map | filter | M lookups/s (warm) | warm wall ms | kernel ms | first call ms | IR ops |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for name, filter, s in rows:
        lines.append(f"| {name} | {filter} | {args.lookups / s['warm_s'] / 1e6:.1f} | "
                     f"{s['warm_s'] * 1e3:.1f} | {s['kernel_ms']:.1f} | {s['first_s'] * 1e3:.0f} | "
                     f"{s['ops']} |")
    os.makedirs(args.out, exist_ok=True)
    with atomic_write(os.path.join(args.out, "bench_lookup.md")) as f:
        f.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
