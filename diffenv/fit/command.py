"""The ``diffenv fit`` subcommand: fit maps of a scene file to target images.

``diffenv fit SCENE --targets a.exr [b.exr ...] [--cameras I ...] [--light-angles DEG ...]
[--masks m.png ...] --param environment [--param objects.0.bump] --iterations N --lr X
[--loss auto|l2|l1|relative|log] [--spp N] [--seed S] [--views K]
[--init scene|constant|targets|sun|VALUE|FILE]
[--parameterization auto|log|linear] [--smoothness auto|none|tv:1e-3]
[--smoothness-scale absolute|targets] [--schedule warmup_cosine|
constant|cosine|exponential] [--levels auto|L|F,F,...] [--coverage-floor X|none]
[--coverage-prior auto|none|X]
[--checkpoint-every N] [--log-every N] -o DIR [--resume] [--no-progress]
[--shared-samples] [--width W] [--height H] [--force]``

:func:`configure` adds the arguments to a parser, :func:`run` runs the fit from the parsed
arguments and returns the exit status: 0, or 130 after Ctrl-C (the state is saved; continue
with ``--resume``). Bad input raises CliError / ValueError / FileNotFoundError / SceneError /
ImageError, which the command line reports in one line, naming the flag; the options are
checked here before :func:`diffenv.fit.fit` checks the rest. A folder holding a checkpoint is
refused unless ``--resume`` continues it or ``--force`` overwrites it; flags without effect
(``--light-angles`` on a scene without lights, ``--views`` of more targets than given) are
refused. ``--init constant`` starts an environment at the targets' mean value and heights at
0. Tone-mapped PNG previews of the fitted maps are written beside their EXR files.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

from .. import _checks
from ..commands.common import CliError, check_size_overrides, load_scene_file
from . import (CHECKPOINT_NAME, DEFAULT_AVERAGE, DEFAULT_COVERAGE_FLOOR,
               DEFAULT_COVERAGE_PRIOR, DEFAULT_SCHEDULE, LOSSES,
               PARAMETERIZATIONS, SCHEDULES, SMOOTHNESS, SMOOTHNESS_SCALES, Target, fit)
from .auto import AUTO

__all__ = ["HELP", "configure", "run"]

HELP = "fit an environment/height map to target images"
OWNER = "diffenv fit"


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``diffenv fit`` to ``parser``."""
    parser.add_argument("scene", help="scene file (.toml)")
    parser.add_argument("--targets", nargs="+", required=True,
                        help="target images (EXR/PNG), one per camera unless --cameras is given")
    parser.add_argument("--cameras", nargs="+", type=int, default=None,
                        help="camera index of each target")
    parser.add_argument("--light-angles", nargs="+", type=float, default=None, metavar="DEG",
                        help="light angle of each target (the seed's rotating light)")
    parser.add_argument("--masks", nargs="+", default=None, help="mask image of each target")
    parser.add_argument("--param", action="append", default=None,
                        help="parameter to fit: environment | objects.<i>.bump (repeatable)")
    parser.add_argument("--iterations", type=int, default=200, help="iterations in all")
    parser.add_argument("--lr", type=float, default=0.05, help="Adam's learning rate")
    parser.add_argument("--loss", choices=("auto",) + tuple(LOSSES), default="auto",
                        help="the data term; auto: relative behind rough conductors of "
                             "alpha >= 0.1 with --init sun, else l2")
    parser.add_argument("--spp", type=int, default=1, help="samples per pixel of each render")
    parser.add_argument("--seed", type=int, default=0, help="seed of the samples and views")
    parser.add_argument("--views", type=int, default=None,
                        help="random targets per iteration (default: all)")
    parser.add_argument("--init", default="scene",
                        help="scene (the scene's map) | constant (environment: the targets' "
                             "mean; heights: 0) | targets (environment: the targets "
                             "back-projected; heights: photometric stereo) | sun "
                             "(environment behind mirrors or rough conductors: the sun "
                             "first, in its own cap) | a number | a file (.npy, .exr)")
    parser.add_argument("--parameterization", choices=PARAMETERIZATIONS, default="auto",
                        help="log or linear texels (auto: log for environments)")
    parser.add_argument("--smoothness", default="auto",
                        help="tv[:WEIGHT], laplacian[:WEIGHT], none, or auto (TV on the "
                             "environment behind rough conductors of alpha >= 0.1; "
                             "diffenv.fit.auto)")
    parser.add_argument("--smoothness-scale", choices=SMOOTHNESS_SCALES, default="absolute",
                        help="the smoothness weight as given, or times the data term of a "
                             "black render (targets: the same balance at any brightness)")
    parser.add_argument("--schedule", choices=SCHEDULES, default=DEFAULT_SCHEDULE,
                        help="learning-rate schedule")
    parser.add_argument("--levels", default="auto",
                        help="coarse-to-fine levels: auto | a count (1: none) | the "
                             "iteration fractions of the levels, coarsest first (e.g. 1,1,2)")
    parser.add_argument("--coverage-floor", default=str(DEFAULT_COVERAGE_FLOOR),
                        help="scale the steps of barely seen texels (the fraction of the "
                             "median texel's information at which they take full steps; 0: "
                             "only freeze unseen texels; none: plain Adam)")
    parser.add_argument("--coverage-prior", default="auto",
                        help="pull barely covered texels, and texels finer than the pixels' "
                             "footprints, towards their neighbours at this rate in [0, 1] "
                             "(diffenv.fit.prior; 0 or none: off; auto: off behind rough "
                             "conductors of alpha >= 0.1, else "
                             f"{DEFAULT_COVERAGE_PRIOR})")
    parser.add_argument("--average", default=str(DEFAULT_AVERAGE),
                        help="report the moving average of the iterates with this decay in "
                             "[0, 1) (fit(average=); 0 or none: the last iterate)")
    parser.add_argument("--checkpoint-every", type=int, default=100,
                        help="iterations between checkpoints")
    parser.add_argument("--log-every", type=int, default=10,
                        help="iterations between loss read-backs (progress bar)")
    parser.add_argument("--width", type=int, default=None,
                        help="render (and expect targets) this wide (alone: keeps the aspect)")
    parser.add_argument("--height", type=int, default=None,
                        help="render (and expect targets) this high (alone: keeps the aspect)")
    parser.add_argument("-o", "--output", required=True, help="output folder (created)")
    parser.add_argument("--resume", action="store_true", help="continue from the checkpoint")
    parser.add_argument("--force", action="store_true",
                        help="overwrite a checkpoint in the output folder (start afresh)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--shared-samples", action="store_true",
                        help="one render per view for loss and gradient (cheaper, biased; "
                             "default: independent samples, fit(decorrelate=True))")


def _parse_init(text: str, params: list[str], targets: list[str]):
    """``--init``: "scene", "constant" (per parameter, module docstring), a number or a file."""
    if text == "constant":
        from ..io import read_image
        mean = float(np.mean([np.mean(read_image(path)[..., :3]) for path in targets]))
        # Environments are fitted in log space: a black target mean would be log(0).
        return {name: (max(mean, 1e-3) if name == "environment" else 0.0) for name in params}
    if text == "scene":
        return "scene"
    try:
        return float(text)
    except ValueError:
        return text


def _parse_levels(text: str):
    """``--levels``: "auto", a count, or comma-separated iteration fractions."""
    if text == "auto":
        return "auto"
    try:
        values = [float(part) for part in text.split(",")]
    except ValueError:
        raise CliError(f"{OWNER}: --levels must be auto, a level count or comma-separated "
                       f"iteration fractions, got {text!r}") from None
    if len(values) == 1 and values[0].is_integer():
        return int(values[0])
    return tuple(values)


def _parse_floor(text: str, flag: str = "--coverage-floor", allowed: str = "in [0, 1]"):
    """``--coverage-floor`` (or ``--coverage-prior``, ``--average``): a number or "none"
    (the range, named in the error as ``allowed``, is fit()'s to check)."""
    if text.lower() == "none":
        return None
    try:
        return float(text)
    except ValueError:
        raise CliError(f"{OWNER}: {flag} must be a number {allowed} or none, got "
                       f"{text!r}") from None


def _parse_smoothness(text: str | None):
    if text is None or text.lower() == "none":
        return None
    if text.lower() == AUTO:
        return AUTO
    kind, _, weight = text.partition(":")
    try:
        return (kind, float(weight) if weight else 1.0)
    except ValueError:
        raise ValueError(f"diffenv fit: --smoothness must be KIND[:WEIGHT] with KIND in "
                         f"{SMOOTHNESS}, got {text!r}") from None


def _targets(args) -> list[Target]:
    count = len(args.targets)
    for option, values in (("--cameras", args.cameras), ("--light-angles", args.light_angles),
                           ("--masks", args.masks)):
        if values is not None and len(values) != count:
            raise ValueError(f"diffenv fit: {option} needs one value per target ({count}), "
                             f"got {len(values)}")
    return [Target(path, camera=None if args.cameras is None else args.cameras[i],
                   light_angle=None if args.light_angles is None else args.light_angles[i],
                   mask=None if args.masks is None else args.masks[i])
            for i, path in enumerate(args.targets)]


def _check(args, scene) -> None:
    """The options, by flag name, before anything renders (module docstring)."""
    for flag, value in (("--iterations", args.iterations), ("--spp", args.spp),
                        ("--checkpoint-every", args.checkpoint_every),
                        ("--log-every", args.log_every)):
        _checks.count(OWNER, flag, value)
    _checks.positive(OWNER, "--lr", args.lr)
    _checks.seed(OWNER, args.seed, name="--seed")
    check_size_overrides(OWNER, args.width, args.height)
    if args.views is not None:
        _checks.count(OWNER, "--views", args.views)
        if args.views > len(args.targets):
            raise CliError(f"{OWNER}: --views {args.views} asks for more targets per "
                           f"iteration than the {len(args.targets)} given")
    if args.light_angles is not None and not scene.lights:
        raise CliError(f"{OWNER}: --light-angles rotates the scene's lights, but "
                       f"{args.scene} has none")
    checkpoint = Path(args.output) / CHECKPOINT_NAME
    if checkpoint.is_file() and not (args.resume or args.force):
        raise CliError(f"{OWNER}: {str(checkpoint)!r} holds an earlier fit: continue it with "
                       f"--resume, or overwrite it with --force")
    if args.resume and not checkpoint.is_file():
        logging.getLogger("diffenv").warning("%s: --resume: no checkpoint in %s; starting "
                                             "afresh", OWNER, args.output)


def _previews(output: Path, params: list[str]) -> None:
    """``<param>.png`` beside each fitted map's ``<param>.exr`` (default tone mapping)."""
    from ..io import read_image, write_image
    from ..tonemap import tonemap
    for name in params:
        exr = output / f"{name.replace('.', '_')}.exr"
        if exr.is_file():
            image = read_image(exr)
            if image.shape[-1] == 1 and "bump" in name:      # heights: min..max as grey
                low, high = float(image.min()), float(image.max())
                write_image(exr.with_suffix(".png"), (image - low) / max(high - low, 1e-12))
            else:
                write_image(exr.with_suffix(".png"), tonemap(image))


def run(args) -> int:
    """Run ``diffenv fit`` from parsed arguments; returns 0, or 130 after Ctrl-C (saved)."""
    scene = load_scene_file(args.scene, args.width, args.height)
    _check(args, scene)
    targets, params = _targets(args), args.param or ["environment"]
    try:
        result = fit(scene, targets, params=params,
                     iterations=args.iterations, lr=args.lr, loss=args.loss, spp=args.spp,
                     seed=args.seed, views_per_iteration=args.views,
                     init=_parse_init(args.init, params, args.targets),
                     parameterization=args.parameterization,
                     smoothness=_parse_smoothness(args.smoothness),
                     smoothness_scale=args.smoothness_scale, schedule=args.schedule,
                     levels=_parse_levels(args.levels),
                     coverage_floor=_parse_floor(args.coverage_floor),
                     coverage_prior=(AUTO if args.coverage_prior.lower() == AUTO else
                                     _parse_floor(args.coverage_prior, "--coverage-prior")),
                     average=_parse_floor(args.average, "--average", "in [0, 1)"),
                     output_dir=args.output, checkpoint_interval=args.checkpoint_every,
                     log_interval=args.log_every, resume=args.resume,
                     progress=not args.no_progress, decorrelate=not args.shared_samples)
    except KeyboardInterrupt:
        print(f"diffenv fit: interrupted; state saved in {args.output} (continue with --resume)",
              file=sys.stderr)
        return 130
    _previews(Path(args.output), params)
    final = f"{result.losses[-1]:.6g}" if len(result.losses) else "n/a"
    print(f"diffenv fit: {result.iterations} iterations, final loss {final}, "
          f"wrote {args.output}", file=sys.stderr)
    return 0

