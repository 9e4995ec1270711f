"""What each ingredient of the unbiased estimator buys: relMSE and warm time, one at a time.

    python -m experiments.unbiased_proto [--size 128] [--reference-spp 32768] [--seeds 3]
        [--repeats 5] [--spp 16 64] [--scenes NAME ...] [--variants INDEX ...] [--name STEM]

Scenes: glossy_sphere_a005, glossy_sphere_a02 and orange_sky under the seed sky (sun 2·10⁴), prepared as in
:mod:`experiments.estimators` (so the cached reference, Mitsuba ``independent`` in two halves,
is shared with it). Each variant changes one thing against the default estimator (the bright
set's own distribution + BSDF sampling, power heuristic, Sobol points, bordered cube faces,
frozen renders), by swapping what :func:`diffenv.render` reads (its prepared lighting, the
shading's uniform numbers, freezing); the sampling and estimator code is the library's.

* *whole map, random*: BSDF sampling + luminance sampling of the whole map
  (:class:`~diffenv.sampling.environment.EnvironmentSampler`, no bright split) on independent
  TEA random numbers: the path tracer's own estimator;
* *whole map, Sobol*: the same on the scrambled Sobol points;
* *bright set, random*: the default's techniques on independent random numbers;
* *no sky technique*: rough conductors without the default's third technique (the sky
  without its sun on 16² cells per face, :func:`~diffenv.sampling.cache.sky_sampler`) and
  with one bright-set sample per BSDF sample on narrow lobes: the first default;
* *sky technique on texel cells*: the sky technique on the map's own texels instead;
* *no splitting / splitting ×2 / ×4*: one, two or four shading samples (each a BSDF and a
  bright-set sample) per camera sample for every material (the default chooses per
  material: 4 for rough conductors with α < 0.1, 2 for wider lobes, 1 for diffuse);
* *one bright-set sample on narrow lobes*: 1 instead of the default's 2 with the 4 BSDF
  samples of a rough conductor with α < 0.1 (the estimator's ``light_samples``, counted MIS
  weights);
* *bright cells k = 4*: the bright set's cells at 4 × 4 per texel instead of the default;
* *map's own lookup* (instead of the bordered cube faces); *not frozen*; *plain masks*: every
  lane runs every object's shading (no symbolic conditional, :mod:`diffenv.render.conditional`);
* *two sky samples on narrow lobes*: the sky technique sampled twice per camera sample on
  α < 0.1, as on wider lobes (the previous default; the default samples it once there).

Writes ``<name>.md`` (default ``unbiased_proto.md``) atomically.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import sys
from pathlib import Path

import diffenv  # noqa: F401  (sets the variant)

import diffenv.render as render_module
from diffenv.render.conditional import plain_shading
from diffenv.compare import reference_halves
from diffenv.render import frozen, render, sampled
from diffenv.render.camera import tea_uniform_pair
from diffenv.sampling import BrightSampler, environment_sampler
from diffenv.sampling.bright import BRIGHT_THRESHOLD
from diffenv.sampling.cache import cached
from diffenv.sampling.environment import SUN_THRESHOLD
from diffenv.sampling.qmc import opaque_seed

from ._common import RESULTS, provenance, write_text
from .estimators import SCENES as ALL_SCENES
from .estimators import (add_clock_options, apply_clock_options, prepared_scene, relmse,
                          warm_time)

SCENES = ("glossy_sphere_a005", "glossy_sphere_a02", "orange_sky")


def _random_pairs(surface, splits):
    """Independent uniform pairs per lane and technique (TEA of lane, seed and pair)."""
    lanes = surface.lanes
    key = lanes.pixel * lanes.spp + lanes.sample

    def pair(technique: int, split: int):
        return tea_uniform_pair(key * 64 + technique * 8 + split,
                                opaque_seed(lanes.seed) ^ 0x2545F491)
    return pair


@contextlib.contextmanager
def variant(lights=None, splits=None, random=False, own_lookup=False, unfrozen=False,
            plain=False, narrow_light_samples=None, sky="default", narrow_sky_samples=None):
    """Render with one ingredient changed (module docstring); restores everything after.
    ``sky``: the default's sky technique, None (none) or ``sky(env)`` (another sampler)."""
    original = (render_module.prepare_sampled_lighting, sampled._pairs,
                render_module.frozen_render, sampled.CONDUCTOR_LIGHT_SAMPLES,
                sampled.CONDUCTOR_SKY_SAMPLES)

    own = {}

    def prepare(scene, *_):
        default = original[0](scene)
        chosen = default.lights if lights is None else lights(scene.environment)
        radiance = default.radiance
        if own_lookup:     # one callable per map: the frozen render's plan stays the same
            env = scene.environment
            radiance = own.setdefault(id(env), lambda d, a: env.lookup(d, a, assume_unit=True))
        chosen_sky = default.sky if sky == "default" or default.sky is None else (
            None if sky is None else sky(scene.environment))
        # everything else (the diffuse control variate) as the default prepares it
        return dataclasses.replace(default, radiance=radiance, lights=chosen, splits=splits,
                                   sky=chosen_sky)
    render_module.prepare_sampled_lighting = prepare
    if random:
        sampled._pairs = _random_pairs
    if narrow_light_samples is not None:
        sampled.CONDUCTOR_LIGHT_SAMPLES = (narrow_light_samples,
                                           sampled.CONDUCTOR_LIGHT_SAMPLES[1])
    if narrow_sky_samples is not None:
        sampled.CONDUCTOR_SKY_SAMPLES = (narrow_sky_samples, sampled.CONDUCTOR_SKY_SAMPLES[1])
    if unfrozen:      # traced every call, with everything else as the default does it
        render_module.frozen_render = lambda body, state, seed, freeze=True: original[2](
            body, state, seed, freeze=False)
    frozen.clear_frozen()
    try:
        with plain_shading() if plain else contextlib.nullcontext():
            yield
    finally:
        (render_module.prepare_sampled_lighting, sampled._pairs,
         render_module.frozen_render, sampled.CONDUCTOR_LIGHT_SAMPLES,
         sampled.CONDUCTOR_SKY_SAMPLES) = original
        frozen.clear_frozen()


def _whole_map(env):
    return (environment_sampler(env),)


def _texel_sky(env):
    return environment_sampler(env, 0.0, SUN_THRESHOLD, 1)


def _coarse_bright(env):
    return (cached(BrightSampler, env, BRIGHT_THRESHOLD, 4),)


#: (label, options of :func:`variant`); samplers come from the library's cache, so no
#: variant rebuilds one per render.
VARIANTS = (
    ("default (bright set, sky + BSDF, Sobol, frozen)", {}),
    ("whole map, random", {"lights": _whole_map, "random": True}),
    ("whole map, Sobol", {"lights": _whole_map}),
    ("bright set, random", {"random": True}),
    ("no sky technique (the first default)", {"sky": None, "narrow_light_samples": 4}),
    ("sky technique on texel cells", {"sky": _texel_sky}),
    ("no splitting", {"splits": 1}),
    ("splitting ×2", {"splits": 2}),
    ("splitting ×4", {"splits": 4}),
    ("one bright-set sample on narrow lobes", {"narrow_light_samples": 1}),
    ("bright cells k = 4", {"lights": _coarse_bright}),
    ("map's own lookup", {"own_lookup": True}),
    ("not frozen", {"unfrozen": True}),
    ("plain masks", {"plain": True}),
    ("two sky samples on narrow lobes (the previous default)", {"narrow_sky_samples": 2}),
)


def chosen_variants(args) -> tuple:
    """The default and the variants ``--variants`` names (all without it)."""
    if args.variants is None:
        return VARIANTS
    for index in args.variants:
        if not 0 <= index < len(VARIANTS):
            raise SystemExit(f"--variants: {index} is not an index of the {len(VARIANTS)} "
                             f"variants (0 … {len(VARIANTS) - 1})")
    return (VARIANTS[0],) + tuple(VARIANTS[i] for i in sorted(set(args.variants)) if i)


def measure(args) -> list[dict]:
    rows = []
    for name in args.scenes:
        scene = prepared_scene(name, None, args.size)
        truth, noise, _ = reference_halves(scene, args.reference_spp, seed=7)
        # untimed: the first variant timed after loading a scene measured slower than the
        # same configuration later in the table, which skewed every ratio against it
        for spp in args.spp:
            warm_time(lambda seed, spp=spp: render(scene, spp=spp, seed=seed), args.repeats)
        for label, options in chosen_variants(args):
            with variant(**options):
                for spp in args.spp:
                    def call(seed, spp=spp):
                        return render(scene, spp=spp, seed=seed)
                    t = warm_time(call, args.repeats)
                    e = relmse(call, truth, args.seeds)
                    rows.append({"scene": name, "variant": label, "spp": spp, "time_s": t,
                                 "relmse": e, "reference_noise": noise["relmse"]})
                    print(f"[unbiased_proto] {name} {label:>42} {spp:3d} spp: relMSE "
                          f"{e:.3e} {t:.4f} s", flush=True)
    return rows


def markdown(rows: list, args) -> str:
    lines = [f"Image {args.size}², sun 2·10⁴; reference {args.reference_spp} spp (Mitsuba, "
             f"two halves; its own relMSE noise in the heading, contained in every error). "
             f"relMSE: mean of {args.seeds} seeds; time: warm median of {args.repeats} calls "
             f"({args.clock_phrase}); "
             f"*error × time*: relative to the default at the same spp (< 1: the variant is "
             f"better per unit of time at equal error when the error falls as 1/time).", ""]
    for name in args.scenes:
        mine = [r for r in rows if r["scene"] == name]
        lines += [f"### {name} (ref. noise {mine[0]['reference_noise']:.2e})", "",
                  "| variant | " + " | ".join(f"relMSE {s} spp | time {s} spp (s) | error × "
                                              f"time {s} spp" for s in args.spp) + " |",
                  "|---|" + "---:|---:|---:|" * len(args.spp)]
        default = {r["spp"]: r for r in mine if r["variant"] == VARIANTS[0][0]}
        for label, _ in chosen_variants(args):
            cells = []
            for spp in args.spp:
                r = next(x for x in mine if x["variant"] == label and x["spp"] == spp)
                ratio = r["relmse"] * r["time_s"] / (default[spp]["relmse"] * default[spp]["time_s"])
                cells.append(f"{r['relmse']:.3g} | {r['time_s']:.4f} | {ratio:.2f}")
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.unbiased_proto",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--reference-spp", type=int, default=32768)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--spp", type=int, nargs="+", default=[16, 64])
    parser.add_argument("--scenes", nargs="+", default=list(SCENES), choices=ALL_SCENES)
    parser.add_argument("--name", default="unbiased_proto", help="results file stem")
    parser.add_argument("--variants", type=int, nargs="+", default=None,
                        help="indices into the table of variants (0, the default, is always "
                             "measured: the ratios are against it)")
    add_clock_options(parser)
    parser.add_argument("-o", "--out", default=str(RESULTS))
    args = parser.parse_args(argv)
    args.clock_phrase = apply_clock_options(args)
    rows = measure(args)
    text = ("# What each ingredient of the unbiased estimator buys\n\n"
            + provenance("unbiased_proto", sys.argv[1:] if argv is None else argv)
            + markdown(rows, args))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / f"{args.name}.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
