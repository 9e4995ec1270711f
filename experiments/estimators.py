"""Both estimators against Mitsuba's path tracer at its best: error, time, slopes, speed-ups.

    python -m experiments.estimators [--size 128] [--reference-spp 32768] [--seeds 3]
        [--repeats 5] [--scenes ...] [--sun-radiances 0] [--without-seed-sky]
        [--no-startup | --startup-only]
        [--threads N] [--clock wall|process] [--min-seconds 0.25] [--name STEM] [-o DIR]

Scenes: the glossy seed spheres (GGX α = 0.05, 0.2, 0.5, 6×64² cube) and the sky-lit orange
(bump-mapped diffuse, 256×512 lat-long), under the seed sky (sun 2·10⁴) and the same sky with
``sun_radiance`` replaced (default 0: no sun). Cameras resized to ``--size``². A cube map is
handed to Mitsuba as a 4096×2048 lat-long resample (``reference.envmap_height`` = 2048), so
that the resampling's blur stays below the reference's noise.

* diffenv: :func:`diffenv.render` with ``estimator`` = "unbiased" and "prefiltered" (each
  with the renderer's defaults: silhouette and light-boundary pixels' extra samples by
  material, :mod:`diffenv.render.edges`, with the unbiased one) at 1, 4, 16, 64, 256 spp
  (unbiased also at 1024 and 4096: does its error keep falling to the reference's noise?).
  Warm time: median of ``--repeats`` calls, or of as many more as span ``--min-seconds``
  (at most 400), after two untimed ones (so the render is frozen,
  :mod:`diffenv.render.frozen`), each ending with the image on the host.
  Error: relative MSE (compare.py's metric) against the reference, mean of ``--seeds`` seeds.
* Mitsuba ``path`` (the scene's reference translation, ``max_depth`` = bounces + 1) with each
  of its samplers, at 1, 2, 4, …, 256 spp, timed the same way, through ``mi.render`` frozen
  by ``dr.freeze`` (seed as an argument) and plain ``mi.render``; one Mitsuba scene alive at
  a time. The best frozen sampler at 256 spp is extended to 2048 spp.
* Reference: Mitsuba ``independent`` at ``--reference-spp`` in two independent halves,
  whose difference gives its own noise (:mod:`diffenv.trust`), contained in every error.
* Equal-error speed-up (:func:`diffenv.compare.equal_error_speedup`, log–log interpolation):
  against each sampler's curve, the smallest over samplers ("best sampler"), frozen and plain.
  Right after each Mitsuba curve, each diffenv point is timed in turns with the one or two
  Mitsuba points of that curve its speed-up reads (the cheapest point where it already has
  the lower error, or the two whose errors straddle diffenv's): ``--repeats`` rounds, in
  each a block of back-to-back calls of each render (≥ 0.05 s, after one untimed call),
  the median of the block medians; a slow spell of the shared machine then slows both
  sides of the ratio, and each side is timed warm. A speed-up beyond
  the curve (extrapolated) uses the curve's own times and diffenv's time measured alone
  right after it. The table's time is the median of diffenv's times over the samplers.
  Slope: least squares of log relMSE on log spp over diffenv's 1–256 spp.
* Start-up (``--no-startup`` skips it, ``--startup-only`` runs it alone): the first render
  (16 spp) in a fresh process with an empty kernel cache, preprocessing (sampler build or
  prefilter), tracing and compilation included, the median of ``--startup-runs`` processes
  taken in turns; and the preprocessing alone, warm, for a new map of the same size.

``--threads 1 --clock process`` times both renderers single-threaded in this process's CPU
time, which other programs on a shared machine do not inflate (the wall-clock default is
what a user of the whole machine sees).

Writes ``<name>.md`` and ``<name>.json`` (default ``estimators``) atomically.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import diffenv  # noqa: F401  (sets the variant)
import drjit as dr
import mitsuba as mi
import numpy as np

from diffenv.compare import equal_error_speedup, error_metrics, reference_halves
from diffenv.io import write_json_atomic
from diffenv.maps import CubeMap
from diffenv.reference import build_scenes
from diffenv.render import render

from ._common import RESULTS, provenance, write_text
from .prefiltered import scene_variant

SCENES = ("glossy_sphere_a005", "glossy_sphere_a02", "glossy_sphere_a05", "orange_sky")
ESTIMATORS = ("unbiased", "prefiltered")
DIFFENV_SPP = (1, 4, 16, 64, 256)
FLOOR_SPP = (1024, 4096)
SAMPLERS = ("independent", "stratified", "multijitter", "orthogonal", "ldsampler")
MITSUBA_SPP = tuple(2 ** k for k in range(9))
EXTENDED_SPP = (512, 1024, 2048)
#: Lat-long height Mitsuba sees a cube map as (module docstring).
ENVMAP_HEIGHT = 2048


#: The clock of :func:`warm_time`: wall time (default), or this process's CPU time
#: (``--clock process``: with ``--threads 1`` it counts only the work of the render, not the
#: time other programs on a shared machine take from it).
CLOCK = {"clock": time.perf_counter}
#: Calls of :func:`warm_time` beyond ``--repeats``: as many as span ``--min-seconds`` of
#: calls (at most MAX_TIMED_CALLS), so that a load spike of the shared machine shorter than
#: half that span cannot move a short render's median (five 1 ms calls span only 5 ms).
#: Longer slow spells reach a whole measurement: speed-ups take both renderers' times in
#: turns, by blocks (:func:`interleaved_times`).
TIMING = {"min_seconds": 0.25}
MAX_TIMED_CALLS = 400
#: Seconds of back-to-back calls per block of :func:`interleaved_times`.
BLOCK_SECONDS = 0.05


def add_clock_options(parser: argparse.ArgumentParser) -> None:
    """``--threads`` and ``--clock`` (module docstring), for every timing experiment."""
    parser.add_argument("--threads", type=int, default=None,
                        help="Dr.Jit worker threads for both renderers (default: all cores)")
    parser.add_argument("--clock", choices=("wall", "process"), default="wall",
                        help="what a time is: wall-clock, or this process's CPU time")
    parser.add_argument("--min-seconds", type=float, default=TIMING["min_seconds"],
                        help="each warm median spans at least this many seconds of calls")


def apply_clock_options(args) -> str:
    """Set the thread count and :data:`CLOCK` from :func:`add_clock_options`' arguments;
    returns how the times were taken, for the results file."""
    if args.threads is not None:
        dr.set_thread_count(args.threads)
    CLOCK["clock"] = time.process_time if args.clock == "process" else time.perf_counter
    TIMING["min_seconds"] = args.min_seconds
    return (f"{'CPU time of this process' if args.clock == 'process' else 'wall clock'}, "
            f"{args.threads or 'all'} Dr.Jit thread(s)")


def warm_time(call, repeats: int) -> float:
    """Median seconds of ``call(seed) -> image`` (to numpy) after two untimed calls, over
    ``repeats`` calls or as many more as span ``TIMING["min_seconds"]`` (:data:`TIMING`)."""
    clock = CLOCK["clock"]
    np.asarray(call(10_000))
    np.asarray(call(10_001))
    times: list[float] = []
    while (len(times) < repeats or sum(times) < TIMING["min_seconds"]) and \
            len(times) < max(repeats, MAX_TIMED_CALLS):
        start = clock()
        np.asarray(call(20_000 + len(times)))
        times.append(clock() - start)
    return statistics.median(times)


def interleaved_times(calls: list, repeats: int) -> list[float]:
    """Median seconds of each ``call(seed) -> image`` (to numpy), the calls taken in turns
    by blocks: each round gives every call one untimed call (it warms the caches the other
    renderer used) and then a block of timed calls back to back, as many as span
    :data:`BLOCK_SECONDS` (at least one); ``repeats`` rounds, and the median of each call's
    block medians. A slow spell of the shared machine then slows both renderers of a ratio,
    and each is timed warm, as a user rendering with it repeatedly sees it (calls
    alternating one by one had each find the other's data in the caches: diffenv's 1-spp
    renders took 1.5–2× their warm time, *development*)."""
    clock = CLOCK["clock"]
    blocks: list[list[float]] = [[] for _ in calls]
    seed = 20_000
    for _ in range(max(1, repeats)):
        for call, medians in zip(calls, blocks):
            np.asarray(call(10_000))
            taken: list[float] = []
            while not taken or (sum(taken) < BLOCK_SECONDS and len(taken) < MAX_TIMED_CALLS):
                start = clock()
                np.asarray(call(seed))
                taken.append(clock() - start)
                seed += 1
            medians.append(statistics.median(taken))
    return [statistics.median(m) for m in blocks]


def relmse(call, truth: np.ndarray, seeds: int) -> float:
    return statistics.mean(error_metrics(np.asarray(call(s))[..., :3], truth)["relmse"]
                           for s in range(seeds))


def diffenv_call(scene, estimator: str, spp: int):
    return lambda seed: render(scene, spp=spp, seed=seed, estimator=estimator)


def measure_diffenv(scene, truth, args) -> dict:
    """Errors of both estimators (times come from :func:`diffenv_times`, interleaved)."""
    rows = {}
    for estimator in ESTIMATORS:
        spps = DIFFENV_SPP + (FLOOR_SPP if estimator == "unbiased" else ())
        points = []
        for spp in spps:
            e = relmse(diffenv_call(scene, estimator, spp), truth,
                       1 if spp >= 256 else args.seeds)
            points.append({"spp": spp, "relmse": e})
            print(f"  diffenv {estimator:>11} {spp:5d} spp: relMSE {e:.3e}", flush=True)
        rows[estimator] = points
    return rows


def diffenv_times(scene, args) -> dict:
    """{"estimator spp": warm seconds}, measured now (right after a Mitsuba curve)."""
    return {f"{e} {spp}": warm_time(diffenv_call(scene, e, spp), args.repeats)
            for e in ESTIMATORS for spp in DIFFENV_SPP}


def mitsuba_call(loaded, frozen: bool):
    """``call(seed, spp) -> image`` of a loaded Mitsuba scene: ``mi.render`` frozen by
    ``dr.freeze`` (one recording per spp, a literal of the trace; replays for the seeds) or
    plain."""
    if frozen:
        function = dr.freeze(lambda sc, seed, spp: mi.render(sc, spp=spp, seed=seed),
                             warn_after=1000)
        return lambda seed, spp: function(loaded, mi.UInt32(seed), spp)
    return lambda seed, spp: mi.render(loaded, spp=spp, seed=seed)


def mitsuba_curve(call, truth, spps, args) -> list[dict]:
    points = []
    for spp in spps:
        t = warm_time(lambda s: call(s, spp), args.repeats)
        e = relmse(lambda s: call(s, spp), truth, 1 if spp >= 256 else args.seeds)
        points.append({"spp": spp, "time_s": t, "relmse": e})
    return points


def bracket(error: float, curve: list[dict]) -> list[dict] | None:
    """The points of a Mitsuba curve (ascending spp) that an equal-error speed-up at
    ``error`` reads: the cheapest point where it already reaches ``error`` (at most), the
    first two consecutive points whose errors straddle it (interpolated), else None (beyond
    the curve: extrapolated from its standalone times)."""
    if error >= curve[0]["relmse"]:
        return curve[:1]
    for low, high in zip(curve, curve[1:]):
        if low["relmse"] >= error >= high["relmse"]:
            return [low, high]
    return None


def bracket_times(scene, call, curve: list[dict], ours: dict, args) -> dict:
    """{"estimator spp": {"diffenv": s, "mitsuba": [[spp, s, relMSE], ...]}}: for every
    diffenv point whose error :func:`bracket` places on ``curve``, diffenv's render and the
    one or two Mitsuba renders the speed-up reads, timed in turns
    (:func:`interleaved_times`)."""
    timed = {}
    for estimator, points in ours.items():
        for point in points:
            if point["spp"] not in DIFFENV_SPP:
                continue
            around = bracket(point["relmse"], curve)
            if around is None:
                continue
            calls = [diffenv_call(scene, estimator, point["spp"])] + [
                (lambda seed, spp=p["spp"]: call(seed, spp)) for p in around]
            times = interleaved_times(calls, args.repeats)
            timed[f"{estimator} {point['spp']}"] = {
                "diffenv": times[0],
                "mitsuba": [[p["spp"], t, p["relmse"]] for p, t in zip(around, times[1:])]}
    return timed


def measure_mitsuba(scene, truth, ours: dict, args) -> dict:
    """Every sampler's curves (frozen and plain); after each, diffenv's points timed
    alone (*paired*: within a minute of the curve) and in turns with the Mitsuba points
    their speed-ups read (*interleaved*, :func:`bracket_times`): a speed-up is a ratio of
    times taken together (the shared machine's load drifts over a run, and a slow spell of
    a few seconds had halved a whole pairing's ratios)."""
    curves, paired, interleaved = {}, {}, {}
    for sampler in SAMPLERS:
        (loaded,) = build_scenes(scene, scene.camera(0).sensor_dict(1, sampler=sampler))
        taken = []
        for spp in MITSUBA_SPP:      # a sampler may round a count up (ldsampler: 1 → 4)
            loaded.sensors()[0].sampler().set_sample_count(spp)
            taken.append(int(loaded.sensors()[0].sampler().sample_count()))
        spps = tuple(sorted(set(taken)))
        for frozen in (True, False):
            key = f"{sampler}, {'frozen' if frozen else 'plain'}"
            call = mitsuba_call(loaded, frozen)
            curves[key] = mitsuba_curve(call, truth, spps, args)
            paired[key] = diffenv_times(scene, args)
            interleaved[key] = bracket_times(scene, call, curves[key], ours, args)
            last = curves[key][-1]
            print(f"  mitsuba {key:>24}: {last['spp']} spp relMSE {last['relmse']:.3e} "
                  f"{last['time_s']:.4f} s", flush=True)
            del call
        del loaded
    best = min(SAMPLERS, key=lambda s: curves[f"{s}, frozen"][-1]["time_s"]
               * curves[f"{s}, frozen"][-1]["relmse"])
    (loaded,) = build_scenes(scene, scene.camera(0).sensor_dict(1, sampler=best))
    curves[f"{best}, frozen"] += mitsuba_curve(mitsuba_call(loaded, True), truth,
                                               EXTENDED_SPP, args)
    del loaded
    return {"curves": curves, "best_at_256": best, "paired": paired,
            "interleaved": interleaved}


def speedups(estimator: str, point: dict, mitsuba: dict, kind: str) -> dict:
    """Equal-error speed-up of a diffenv point against every sampler (``kind`` frozen/plain)
    and the smallest of them (the best sampler for that error). Where the error lies on a
    sampler's curve (at most / interpolated) the ratio is of the times taken in turns
    (:func:`bracket_times`); beyond it (extrapolated), of the curve's standalone times and
    diffenv's time measured right after the curve. ``time_s``: the median of diffenv's
    times over the samplers."""
    each, times = {}, []
    name = f"{estimator} {point['spp']}"
    for key, curve in mitsuba["curves"].items():
        if not key.endswith(kind):
            continue
        together = mitsuba["interleaved"].get(key, {}).get(name)
        if together is not None:
            t = together["diffenv"]
            points = [(time_s, error) for _, time_s, error in together["mitsuba"]]
        else:
            t = mitsuba["paired"][key][name]
            points = [(p["time_s"], p["relmse"]) for p in curve]
        times.append(t)
        each[key] = equal_error_speedup(point["relmse"], t, points)
    best = min(each, key=lambda k: each[k]["speedup"])
    return {"best": best, "time_s": statistics.median(times), **each[best]}


def slope(points: list) -> float:
    spp = [p["spp"] for p in points if p["spp"] in DIFFENV_SPP]
    err = [p["relmse"] for p in points if p["spp"] in DIFFENV_SPP]
    return float(np.polyfit(np.log(spp), np.log(err), 1)[0])


def prepared_scene(name: str, sun, size: int):
    scene = scene_variant(name, sun)
    for camera in scene.cameras:
        camera.width = camera.height = size
    if isinstance(scene.environment, CubeMap):
        scene.reference.envmap_height = ENVMAP_HEIGHT
    return scene


def run_case(name: str, label: str, sun, args) -> dict:
    scene = prepared_scene(name, sun, args.size)
    start = time.perf_counter()
    truth, noise, _ = reference_halves(scene, args.reference_spp, seed=7, progress=False)
    print(f"[estimators] {label} / {name}: reference {time.perf_counter() - start:.0f} s, "
          f"its relMSE noise {noise['relmse']:.2e}", flush=True)
    ours = measure_diffenv(scene, truth, args)
    theirs = measure_mitsuba(scene, truth, ours, args)
    table = {}
    for estimator, points in ours.items():
        table[estimator] = []
        for p in points:
            if p["spp"] in DIFFENV_SPP:
                frozen = speedups(estimator, p, theirs, "frozen")
                table[estimator].append({**p, "time_s": frozen["time_s"], "frozen": frozen,
                                         "plain": speedups(estimator, p, theirs, "plain")})
    return {"scene": name, "environment": label, "sun_radiance": sun,
            "reference_noise": noise["relmse"], "diffenv": ours, "mitsuba": theirs,
            "speedups": table, "slopes": {e: slope(p) for e, p in ours.items()},
            "mitsuba_slope": slope(theirs["curves"][f"{theirs['best_at_256']}, frozen"])}


# ------------------------------------------------------------------------------------------
#  Start-up
# ------------------------------------------------------------------------------------------

_COLD = """
import sys, time
import diffenv, drjit as dr, numpy as np
from diffenv.render import render
from diffenv.scene_toml import load_scene
scene = load_scene(sys.argv[1])
for camera in scene.cameras:
    camera.width = camera.height = int(sys.argv[2])
start = time.perf_counter()
np.asarray(render(scene, spp=16, estimator=sys.argv[3]))
print(time.perf_counter() - start)
"""


def startup(args) -> list[dict]:
    """First calls in fresh processes with empty kernel caches, ``--startup-runs`` of each
    (scene, estimator), taken in turns (run 1 of every case, then run 2, ...): this
    machine's speed drifts within minutes, and a case's runs should not all fall into one
    slow stretch."""
    cases = [(name, estimator) for name in SCENES[:3] for estimator in ESTIMATORS]
    colds = {case: [] for case in cases}
    for run in range(args.startup_runs):
        for name, estimator in cases:
            path = Path(__file__).resolve().parent.parent / "scenes" / f"{name}.toml"
            with tempfile.TemporaryDirectory() as home:
                env = dict(os.environ, HOME=home, DIFFENV_BACKEND=mi.variant().split("_")[0])
                out = subprocess.run([sys.executable, "-c", _COLD, str(path), str(args.size),
                                      estimator], capture_output=True, text=True, env=env,
                                     timeout=900, check=True)
            colds[name, estimator].append(float(out.stdout.strip().splitlines()[-1]))
            print(f"[estimators] start-up {name} {estimator}, run {run + 1}: first call "
                  f"{colds[name, estimator][-1]:.3f} s", flush=True)
    rows = []
    for name, estimator in cases:
        runs = colds[name, estimator]
        rows.append({"scene": name, "estimator": estimator,
                     "cold_first_s": statistics.median(runs), "cold_runs_s": runs,
                     "preprocess_s": preprocessing_time(name, estimator, args.size)})
        print(f"[estimators] start-up {name} {estimator}: preprocessing "
              f"{rows[-1]['preprocess_s']:.3f} s", flush=True)
    return rows


def preprocessing_time(name: str, estimator: str, size: int) -> float:
    """Seconds to build what a render of a *new* map needs (kernels already compiled): the
    bright sampler and bordered faces, or the prefiltered lighting."""
    from diffenv.render.sampled import prepare_sampled_lighting
    from diffenv.render.shade import prepare_lighting
    scene = prepared_scene(name, None, size)
    prepare = prepare_sampled_lighting if estimator == "unbiased" else prepare_lighting
    base = np.asarray(scene.environment.data)
    times = []
    for k in range(3):
        scene.environment = CubeMap(base * np.float32(1 + 1e-3 * k))
        start = time.perf_counter()
        lighting = prepare(scene)
        dr.eval()
        dr.sync_thread()
        times.append(time.perf_counter() - start)
        del lighting
    return min(times[1:])


# ------------------------------------------------------------------------------------------
#  Report
# ------------------------------------------------------------------------------------------

def _x(value: float) -> str:
    return "—" if not math.isfinite(value) else f"{value:.3g}×"


def markdown(cases: list, starts: list, args) -> str:
    lines = [] if not cases else [
             f"Image {args.size}², reference {args.reference_spp} spp (Mitsuba `independent`, "
             f"two halves; *ref. noise* its relMSE, contained in every error). Times: warm "
             f"medians of {args.repeats} calls or as many more (≤ {MAX_TIMED_CALLS}) as span "
             f"{args.min_seconds:g} s (image on the host), {args.clock_phrase} "
             f"for both renderers. Errors: mean relMSE of "
             f"{args.seeds} seeds (1 at ≥ 256 spp). Speed-up: Mitsuba's time to diffenv's "
             f"error / diffenv's time, against the best of Mitsuba's samplers "
             f"({', '.join(SAMPLERS)}) for that error, with `mi.render` frozen (`dr.freeze`) "
             f"and plain; *how*: interpolated / extrapolated (beyond Mitsuba's 2048 spp) / "
             f"at_most (Mitsuba's cheapest point is already better); interpolated and "
             f"at_most ratios are of diffenv's and Mitsuba's renders timed in turns, by "
             f"blocks of back-to-back calls (module docstring).", ""]
    for case in cases:
        lines += [f"### {case['scene']}, {case['environment']} (ref. noise "
                  f"{case['reference_noise']:.2e})", "",
                  "| estimator | spp | relMSE | time (s) | speed-up vs frozen best (sampler, "
                  "how) | speed-up vs plain best |", "|---|---:|---:|---:|---|---:|"]
        for estimator, rows in case["speedups"].items():
            for r in rows:
                f, p = r["frozen"], r["plain"]
                lines.append(f"| {estimator} | {r['spp']} | {r['relmse']:.3g} | "
                             f"{r['time_s']:.4f} | {_x(f['speedup'])} "
                             f"({f['best'].split(',')[0]}, {f['kind']}) | {_x(p['speedup'])} |")
        floor = [p for p in case["diffenv"]["unbiased"] if p["spp"] in FLOOR_SPP]
        best = case["mitsuba"]["best_at_256"]
        curve = case["mitsuba"]["curves"][f"{best}, frozen"]
        lines += ["", f"Slope of log relMSE on log spp (1–256): unbiased "
                  f"{case['slopes']['unbiased']:.2f}, prefiltered "
                  f"{case['slopes']['prefiltered']:.2f}, Mitsuba {best} (frozen) "
                  f"{case['mitsuba_slope']:.2f}. Unbiased at " +
                  ", ".join(f"{p['spp']} spp: {p['relmse']:.2e} "
                            f"({p['relmse'] / case['reference_noise']:.2g}× ref. noise)"
                            for p in floor) + ". Mitsuba " + best + " frozen: " +
                  ", ".join(f"{p['spp']}: {p['relmse']:.2e} / {p['time_s']:.4f} s"
                            for p in curve) + ".", ""]
    if starts:
        runs = len(starts[0]["cold_runs_s"])
        lines += ["### Start-up (6×64² cube)", "",
                  f"First call: `render(scene, spp=16)` of the {args.size}² image in a fresh "
                  f"process with an empty kernel cache (compilation included), the median of "
                  f"{runs} processes per row, taken in turns across the rows; preprocessing: "
                  f"what a render of a *new* map builds, its kernels compiled (best of 2).", "",
                  "| scene | estimator | first call, fresh process (s): median | "
                  "min – max | preprocessing, warm (s) |",
                  "|---|---|---:|---:|---:|"]
        lines += [f"| {r['scene']} | {r['estimator']} | {r['cold_first_s']:.3f} | "
                  f"{min(r['cold_runs_s']):.3f} – {max(r['cold_runs_s']):.3f} | "
                  f"{r['preprocess_s']:.3f} |" for r in starts]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.estimators",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--reference-spp", type=int, default=32768)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--scenes", nargs="+", default=list(SCENES), choices=SCENES)
    parser.add_argument("--sun-radiances", type=float, nargs="*", default=[0.0])
    parser.add_argument("--without-seed-sky", action="store_true",
                        help="only the --sun-radiances variants, not the seed sky itself")
    parser.add_argument("--no-startup", action="store_true")
    parser.add_argument("--startup-runs", type=int, default=3,
                        help="fresh processes per start-up row (their median is reported)")
    parser.add_argument("--startup-only", action="store_true",
                        help="only the start-up step (first call in a fresh process, and the "
                             "preprocessing of a new map)")
    add_clock_options(parser)
    parser.add_argument("--name", default="estimators", help="results file stem")
    parser.add_argument("-o", "--out", default=str(RESULTS))
    args = parser.parse_args(argv)
    args.clock_phrase = apply_clock_options(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    environments = ([] if args.without_seed_sky else [("sky + sun 2·10⁴", None)]) + [
        ("sky, no sun" if s == 0 else f"sky + sun {s:g}", s) for s in args.sun_radiances]
    if not environments:
        parser.error("--without-seed-sky needs at least one --sun-radiances value")
    if args.startup_only and args.no_startup:
        parser.error("--startup-only and --no-startup exclude each other")
    if args.startup_runs < 1:
        parser.error(f"--startup-runs must be at least 1, got {args.startup_runs}")
    cases = [] if args.startup_only else [run_case(name, label, sun, args)
                                          for label, sun in environments
                                          for name in args.scenes]
    starts = [] if args.no_startup else startup(args)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    text = ("# The unbiased and the prefiltered estimator against Mitsuba\n\n"
            + provenance("estimators", sys.argv[1:] if argv is None else argv)
            + f"1-minute load average at the end: {load:.1f} (2 shared cores).\n\n"
            + markdown(cases, starts, args))
    write_text(out / f"{args.name}.md", text)
    write_json_atomic(out / f"{args.name}.json", {"cases": cases, "startup": starts})
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
