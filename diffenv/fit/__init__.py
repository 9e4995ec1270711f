"""Inverse rendering: fit environment maps and height maps to target images by gradient descent.

:func:`fit` renders the scene with :func:`diffenv.render.render` for each target's camera (and,
optionally, its own lights or light angle), compares with the target, back-propagates through
Dr.Jit's AD into the chosen map tensors and takes an Adam step. Every other map of the scene is
held fixed (a detached copy); the scene itself is rendered through copies
(:meth:`diffenv.scene.Scene.replace`) and receives the fitted tensors at the end.

One job per module:

* :mod:`~diffenv.fit.params`: parameter names, parameterisation (log radiance by default),
  initial values, bounds and projection, the smoothness term;
* :mod:`~diffenv.fit.targets`: :class:`Target`, the checked views, render seeds and the views
  of an iteration;
* :mod:`~diffenv.fit.loss`: data terms, decorrelated gradients and the NaN/Inf guard;
* :mod:`~diffenv.fit.settings`: the checked options; :mod:`~diffenv.fit.schedule`: the
  learning-rate schedules; :mod:`~diffenv.fit.auto`: the ``"auto"`` smoothness and prior;
* :mod:`~diffenv.fit.pyramid`: coarse-to-fine levels and the resampling between them;
  :mod:`~diffenv.fit.stage`: one level's parameters, optimiser and step scales;
* :mod:`~diffenv.fit.checkpoint`: the optimiser (Adam's state) and ``checkpoint.npz``;
* :mod:`~diffenv.fit.history`: the loss history, read back in batches;
* :mod:`~diffenv.fit.outputs`: the files of ``output_dir``;
* :mod:`~diffenv.fit.coverage`: :func:`texel_coverage`, the coverage-scaled steps and the
  back-projected start of an environment (``init="targets"``);
  :mod:`~diffenv.fit.photometric`: the photometric-stereo start of a height map;
  :mod:`~diffenv.fit.prior`: the coverage-weighted diffusion prior;
  :mod:`~diffenv.fit.sun`: ``init="sun"``, the sun of an environment fitted first, alone;
* :mod:`~diffenv.fit.command`: the ``diffenv fit`` subcommand.

Inside the loop nothing is read back to the host except at logging iterations (every
``log_interval``) and checkpoints; the learning rate, render seeds and Adam's step count are
opaque inputs, so an iteration's kernels are compiled once and replayed.
Checkpoints are written every ``checkpoint_interval`` iterations, at the end, and when the fit
is interrupted (Ctrl-C: the ``finally`` clause saves before the ``KeyboardInterrupt``
propagates); ``resume=True`` continues from the checkpoint.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import drjit as dr
import mitsuba as mi
import numpy as np

from .. import _checks
from .._signals import deferred_interrupt
from ..render.sampled import light_tables_from
from .auto import (AUTO, coverage_prior_for, is_auto, loss_for, smoothness_for,
                   wide_lobes)
from .checkpoint import CHECKPOINT_NAME, fingerprint, load_checkpoint
from .coverage import backproject, texel_coverage
from .history import History
from .light_tables import LightTables
from .loss import (GRADIENT_LIMIT, LOSSES, black_data_term, data_loss, decorrelated,
                   guard_gradient)
from .outputs import write_outputs
from .photometric import photometric_heights
from .params import (PARAMETERIZATIONS, SMOOTHNESS, SMOOTHNESS_SCALES, Bounds, Parameter,
                     build_parameters, check_names, is_sun, resolve_parameter,
                     scaled_smoothness, scene_maps, smoothness_loss)
from .prior import DEFAULT_RATE
from .pyramid import LevelPlan, resample
from .schedule import DEFAULT_SCHEDULE, SCHEDULES, schedule_factor
from .settings import Optimisation, Reporting
from .stage import Stage, build_stage, full_resolution, rendered_value
from .sun import clipped_views, sun_start
from .targets import Target, View, build_views, views_of_iteration

__all__ = ["fit", "Target", "FitResult", "Progress", "resolve_parameter", "texel_coverage",
           "decorrelated", "guard_gradient", "resample", "LOSSES", "SMOOTHNESS",
           "SMOOTHNESS_SCALES",
           "PARAMETERIZATIONS", "SCHEDULES", "DEFAULT_SCHEDULE", "DEFAULT_COVERAGE_FLOOR",
           "DEFAULT_COVERAGE_PRIOR", "DEFAULT_AVERAGE",
           "CHECKPOINT_NAME", "GRADIENT_LIMIT"]

OWNER = "fit()"
#: Default ``coverage_floor`` of :func:`fit` (:func:`diffenv.fit.coverage.step_scales`).
DEFAULT_COVERAGE_FLOOR = 0.1
#: Default ``average`` of :func:`fit`: the decay of the moving average of the iterates
#: that a fit reports (:class:`~.checkpoint.Optimiser`; a window of ~33 iterations once
#: warmed up). Without it the 256² height fit's normal error rose by half at the start of
#: its finest level, where Adam's first full-rate steps meet noisy texel gradients.
DEFAULT_AVERAGE = 0.97
#: Default ``coverage_prior`` of :func:`fit` (:mod:`diffenv.fit.prior`).
DEFAULT_COVERAGE_PRIOR = DEFAULT_RATE


@dataclass
class Progress:
    """What a ``callback`` receives after the set-up and after every completed iteration.

    ``iteration`` counts the completed iterations: 0 is the start (the initial maps after the
    set-up, e.g. ``init="targets"``; not after a resume), where ``loss`` is None; otherwise
    ``loss`` is the iteration's total loss as a width-1 device array (reading it is a host
    sync, which is the callback's choice); ``params`` maps each name to the map tensor after
    this iteration's step (radiance for environments, heights for height maps), at the map's
    own resolution also in a coarser level (upsampled; lazily evaluated, so unread it costs
    nothing); ``elapsed`` is seconds since :func:`fit` was called; ``level`` is the
    resolution level (0 = the coarsest).
    """

    iteration: int
    loss: Any
    params: dict
    elapsed: float
    level: int = 0


@dataclass
class FitResult:
    """The outcome of :func:`fit`.

    Attributes:
        params (dict[str, mi.TensorXf]): fitted map tensors by name (detached; the scene's
            maps hold them too after the fit).
        losses (numpy.ndarray): total loss of every completed iteration (from the start, also
            across a resume).
        data_losses, smoothness_losses (numpy.ndarray): its two terms.
        learning_rates (numpy.ndarray): the first parameter's learning rate per iteration.
        wall_times (numpy.ndarray): seconds since :func:`fit` was called (its set-up
            included; a resumed fit continues the clock of the interrupted one) after each
            iteration.
        iterations (int): completed iterations.
        level_ends (tuple[int, ...]): the iteration count at the end of each resolution level.
        unseen (dict[str, numpy.ndarray | None]): per name, the texels of the last level the
            views do not see (held at their initial value), without the channel axis; None
            without a coverage floor.
        resumed_from (int | None): iteration the fit resumed from.
        nonfinite_gradients (int): gradient entries the guard replaced
            (:func:`diffenv.fit.loss.guard_gradient`).
        output_dir (Path | None): where the outputs were written.
    """

    params: dict
    losses: np.ndarray
    data_losses: np.ndarray
    smoothness_losses: np.ndarray
    learning_rates: np.ndarray
    wall_times: np.ndarray
    iterations: int
    level_ends: tuple = ()
    unseen: dict = field(default_factory=dict)
    resumed_from: int | None = None
    nonfinite_gradients: int = 0
    output_dir: Path | None = None


def fit(scene, targets, params=("environment",), iterations: int = 200, lr=0.05,
        loss: str = AUTO, spp: int = 1, seed: int = 0, views_per_iteration: int | None = None,
        init="scene", parameterization="auto", smoothness=AUTO,
        smoothness_scale: str = "absolute", schedule=DEFAULT_SCHEDULE,
        levels="auto", coverage_floor: float | None = DEFAULT_COVERAGE_FLOOR,
        coverage_prior: float | str | None = AUTO,
        average: float | None = DEFAULT_AVERAGE, fixed=None,
        radiance_range: tuple = (1e-6, 1e12), height_bound: float = 1e3,
        beta_1: float = 0.9, beta_2: float = 0.999, output_dir=None,
        checkpoint_interval: int | None = 100, log_interval: int = 10, resume: bool = False,
        progress: bool = False, callback: Callable[[Progress], None] | None = None,
        comparison: bool = True, jitter: bool = True, decorrelate: bool = True) -> FitResult:
    """Fit map tensors of ``scene`` so that its renders match ``targets`` (module docstring),
    e.g. ``fit(scene, ["target.exr"], init=0.5, output_dir="out/fit").params["environment"]``.

    Args:
        scene (diffenv.scene.Scene): the scene; fitted maps are written back into it.
        targets: per target an image (``[H, W, 3]`` array / ``mi.TensorXf`` / file) for camera
            i = its position, or a :class:`Target` (camera, lights, light angle, mask, weight).
        params (str | Sequence[str]): maps to fit ("environment", "objects.<i>.bump").
        iterations (int): total iterations (>= 1; with ``resume``, those done before count).
        lr (float | dict): Adam's learning rate (> 0), or one per parameter name.
        loss (str): "auto", "l2", "l1", "relative" or "log" (:mod:`diffenv.fit.loss`);
            "auto" (:mod:`diffenv.fit.auto`): "relative" behind rough conductors of α ≥ 0.1
            from ``init="sun"`` (the renders' noise there is the sun highlight's, about
            proportional to each pixel's value), else "l2".
        spp (int): samples per pixel of each render.
        seed (int): base seed of render samples and view subsets (>= 0).
        views_per_iteration (int | None): targets per iteration (a seeded subset); None = all.
        init: start value per parameter (or a dict by name): "scene" (the map's data), a
            number, a file (.npy of the exact tensor, or an image; cube maps as a cross), an
            array, or "targets" (environments: :func:`~.coverage.backproject` at ``spp``;
            height maps of diffuse objects under lights: photometric stereo,
            :func:`~.photometric.photometric_heights`).
            "sun" (environments behind mirrors and rough conductors: the sun's direction
            from the targets, then a short fit of the texels around it alone;
            :func:`~.sun.sun_start`; "auto" smoothness is then relative to the targets
            clipped to their median pixel, not to the sun's highlight).
        parameterization (str | dict): "auto", "log" or "linear" (:mod:`diffenv.fit.params`).
        smoothness: "auto" (:mod:`diffenv.fit.auto`: TV on the environment behind rough
            conductors of α ≥ 0.1, else none), None, ("tv" | "laplacian", weight), or a dict
            by name.
        smoothness_scale (str): "absolute" (the weights as given) or "targets" (the weights
            times the data term of a black render, e.g. the targets' mean square for L2: the
            same balance of data and prior at any brightness; :mod:`diffenv.fit.params`);
            "auto"'s weight is relative to the targets already.
        schedule: "warmup_cosine" (per level), "constant", "cosine", "exponential" or
            ``iteration -> factor`` (:mod:`diffenv.fit.schedule`).
        levels: coarse-to-fine levels (:mod:`diffenv.fit.pyramid`): "auto", a count (1:
            none) or the levels' iteration fractions, coarsest first.
        coverage_floor (float | None): in [0, 1]; texels with less than this share of the
            median texel's information take smaller steps, unseen ones none
            (:func:`diffenv.fit.coverage.step_scales`); None: plain Adam steps.
        coverage_prior (float | str | None): in [0, 1]; after each step, weakly seen texels,
            and texels finer than their pixels' footprints, move towards their seen
            neighbours (:mod:`diffenv.fit.prior`); None or 0: off (off without ``jitter``
            too); "auto": off behind rough conductors of α ≥ 0.1 (:mod:`diffenv.fit.auto`),
            else :data:`DEFAULT_COVERAGE_PRIOR`.
        average (float | None): β in [0, 1) of the moving average of the iterates that the
            fit reports (callbacks, the result, outputs, each level's start), carried across
            levels (:class:`~.checkpoint.Optimiser`); the losses are the renders' at the
            iterates. None or 0: the last iterate.
        fixed: None, or per parameter (or a dict by name) a mask of the texels to hold at
            their start value: the map's data shape with or without its channel axis, bool or
            numbers (nonzero holds); needs one resolution level (``levels=1``).
        radiance_range (tuple), height_bound (float): environment texels stay within
            (min, max), heights within ±height_bound.
        beta_1, beta_2 (float): Adam's moment decay rates.
        output_dir (str | Path | None): where to write outputs (:mod:`diffenv.fit.outputs`).
        checkpoint_interval (int | None): checkpoint every this many iterations (None: at the
            end and on interruption).
        log_interval (int): read the losses back (one host sync) every this many iterations.
        resume (bool): continue from ``output_dir/checkpoint.npz`` if there (same settings).
        progress (bool): show a tqdm progress bar (stderr), updated every log_interval.
        callback: called with a :class:`Progress` once the set-up is done (iteration 0, the
            start; a fresh fit only) and after every iteration; if it raises (e.g.
            ``KeyboardInterrupt``), the state is saved first.
        comparison (bool): write ``comparison.png`` (renders every target once).
        jitter (bool): jitter pixel samples; False: strata centres, a noise-free loss (tests).
        decorrelate (bool): with jitter, independent primal and gradient renders (unbiased,
            two renders per view; :mod:`diffenv.fit.loss`); False: one shared render.

    Returns:
        FitResult: fitted tensors and per-iteration histories.

    Raises:
        ValueError, TypeError, FileNotFoundError: a bad argument, target, file, or a resume
            with changed settings (named). KeyboardInterrupt: re-raised after saving.
    """
    started = time.perf_counter()      # the set-up (init "targets", coverage) is fit time
    wide = wide_lobes(scene, check_names(OWNER, scene, params))
    _checks.choice(OWNER, "loss", loss, (AUTO,) + LOSSES)
    loss = loss_for(loss, wide, _starts_at_sun(init))
    optimisation = Optimisation.checked(OWNER, iterations, loss, spp, seed, views_per_iteration,
                                        schedule, beta_1, beta_2, jitter, decorrelate,
                                        levels, coverage_floor,
                                        coverage_prior_for(coverage_prior, wide), average)
    reporting = Reporting.checked(OWNER, output_dir, checkpoint_interval, log_interval, resume,
                                  progress, callback, comparison)
    bounds = Bounds.checked(OWNER, radiance_range, height_bound)
    _checks.choice(OWNER, "smoothness_scale", smoothness_scale, SMOOTHNESS_SCALES)
    views = build_views(OWNER, scene, targets, optimisation.loss)
    # with init "sun", "auto"'s weight is relative to the targets without the sun's highlight
    sky_views = (lambda: clipped_views(views)) if _starts_at_sun(init) else (lambda: views)
    resolved = smoothness_for(smoothness, wide,
                              lambda: black_data_term(optimisation.loss, sky_views()))
    fitted = build_parameters(OWNER, scene, params, lr, init, parameterization, resolved,
                              bounds, lambda name: _from_targets(scene, name, views,
                                                                 optimisation.spp),
                              fixed, lambda name: sun_start(scene, name, targets, views,
                                                            optimisation))
    if smoothness_scale == "targets" and not is_auto(smoothness):   # "auto" is relative
        fitted = scaled_smoothness(fitted, _black_scale(optimisation.loss, views))
    run = _Run.start(scene, fitted, views, optimisation, reporting, bounds, started)
    try:
        run.report_start()
        for iteration in range(run.completed, optimisation.iterations):
            run.iterate(iteration)
        run.finished = True
    finally:
        result = run.finish()
    return result


def _starts_at_sun(init) -> bool:
    """Whether ``init`` starts the environment with ``"sun"`` (:mod:`.sun`)."""
    return is_sun(init.get("environment", init.get("default")) if isinstance(init, dict)
                  else init)


def _black_scale(loss: str, views) -> float:
    """The data term of a black render, which ``smoothness_scale="targets"`` multiplies the
    smoothness weights by; refused when it is 0 (black targets: nothing to be relative to)."""
    scale = black_data_term(loss, views)
    if not scale > 0:
        raise ValueError(f"{OWNER}: smoothness_scale='targets' needs targets that are not all "
                         f"black (the data term of a black render is {scale})")
    return scale


def _from_targets(scene, name: str, views, spp: int) -> np.ndarray:
    """The map ``init="targets"`` starts ``name`` from: the back-projected targets for an
    environment, photometric stereo for a height map."""
    if resolve_parameter(scene, name)[1] == "height":
        return photometric_heights(scene, name, views)
    return backproject(scene, name, views, spp)


@dataclass
class _Run:
    """The state of one fit between its iterations."""

    scene: Any                     # the caller's scene (receives the fitted maps at the end)
    held: Any                      # its copy with every other map detached (what is rendered)
    params: list[Parameter]        # the fitted parameters at full resolution
    views: list[View]
    optimisation: Optimisation
    reporting: Reporting
    plan: LevelPlan
    stage: Stage                   # the current level's parameters and optimiser
    fingerprint: dict | None       # None without an output_dir
    history: History | None = None
    completed: int = 0
    resumed_from: int | None = None
    nonfinite_before: int = 0
    nonfinite: Any = field(default_factory=lambda: mi.UInt32(0))
    bar: Any = None
    finished: bool = False
    tables: LightTables = field(default_factory=LightTables)   # the light techniques' map

    @classmethod
    def start(cls, scene, params, views, optimisation, reporting, bounds,
              started: float | None = None) -> "_Run":
        """Plan the levels, set up the first stage, resume from a checkpoint if asked; the
        clock runs from ``started`` (the call of :func:`fit`; a resume continues the
        interrupted fit's clock instead)."""
        plan = LevelPlan.checked(OWNER, optimisation.levels, optimisation.iterations,
                                 [p.map for p in params], [p.shape for p in params])
        holding = [p.name for p in params if p.fixed is not None]
        if holding and plan.count > 1:
            raise ValueError(f"{OWNER}: fixed texels (for {holding}) need one resolution "
                             f"level, got levels={optimisation.levels!r} ({plan.count} "
                             f"levels); pass levels=1")
        fitted = {p.name for p in params}
        held = scene.replace(parameters={name: dr.detach(m.data) for name, m in
                                         scene_maps(scene).items() if name not in fitted})
        checkpoint, out = None, reporting.output_dir
        # Only checkpoints and outputs use the fingerprint (it hashes every target).
        stamp = None if out is None else fingerprint(params, views, optimisation, bounds, plan)
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            if reporting.resume and (out / CHECKPOINT_NAME).is_file():
                checkpoint = load_checkpoint(OWNER, out / CHECKPOINT_NAME, stamp,
                                             optimisation.iterations)
        level = 0 if checkpoint is None else checkpoint.level
        stage = build_stage(level, params, plan, held, views, optimisation)
        if checkpoint is not None:
            stage.optimiser.restore(checkpoint)
        run = cls(scene, held, params, views, optimisation, reporting, plan, stage, stamp)
        run.history = History(optimisation.iterations, started)
        if checkpoint is not None:
            run.history.restore(checkpoint.history, checkpoint.iteration)
            run.completed = run.resumed_from = checkpoint.iteration
            run.nonfinite_before = checkpoint.nonfinite
            run.tables.restore(checkpoint.arrays, held.environment)
        if reporting.progress:
            from tqdm.auto import tqdm
            run.bar = tqdm(total=optimisation.iterations, initial=run.completed, desc="fit",
                           unit="it", dynamic_ncols=True)
        return run

    @property
    def checkpoint_path(self) -> Path | None:
        out = self.reporting.output_dir
        return None if out is None else out / CHECKPOINT_NAME

    def nonfinite_total(self) -> int:
        """Guarded gradient entries so far (a host sync)."""
        return self.nonfinite_before + int(self.nonfinite.numpy()[0])

    def report_start(self) -> None:
        """Call the callback with the start (iteration 0) unless this run resumed."""
        if self.reporting.callback is not None and self.resumed_from is None:
            self.reporting.callback(Progress(0, None, full_resolution(self.stage, self.params),
                                             self.history.elapsed(), self.stage.level))

    def iterate(self, iteration: int) -> None:
        """Render, differentiate, guard and step once; then log, checkpoint, call back."""
        o, level = self.optimisation, self.plan.level_of(iteration)
        if level != self.stage.level:
            # One assignment: an interruption leaves either the old stage or the new one.
            self.stage = build_stage(level, self.params, self.plan, self.held, self.views, o,
                                     previous=self.stage)
        stage = self.stage
        self.history.host["lr"][iteration] = stage.optimiser.set_learning_rate(
            schedule_factor(o.schedule, iteration, *self.plan.bounds(level)))
        thetas = stage.optimiser.thetas()
        scene = self.held.replace(parameters={
            p.name: rendered_value(stage, p, f, thetas[p.name])
            for p, f in zip(stage.params, self.params)})
        chosen = views_of_iteration(len(self.views), o.views_per_iteration, o.seed, iteration)
        fitted = any(p.kind == "environment" for p in stage.params)
        with light_tables_from(self.tables.source(scene, fitted, iteration, level)):
            data = data_loss(scene, self.views, chosen, o, iteration)
        regular = smoothness_loss(stage.params, thetas)
        total = data + regular
        dr.backward(total)
        for p in stage.params:
            self.nonfinite = self.nonfinite + guard_gradient(thetas[p.name])
        self.history.record(iteration, total, data, regular)
        # The step and the count of completed iterations change together: a Ctrl-C between
        # them would have the checkpoint saved on interruption hold this step under the
        # previous count, and a resume would apply it twice. So SIGINT waits for both.
        with deferred_interrupt():
            stage.optimiser.step(stage.scales, stage.diffusion)
            self.completed = iteration + 1
        self.history.stamp(iteration)
        self._report(dr.detach(total))

    def _report(self, total) -> None:
        completed, reporting = self.completed, self.reporting
        last = completed == self.optimisation.iterations
        if completed % reporting.log_interval == 0 or last:
            dr.sync_thread()
            self.history.stamp(completed - 1)
            self.history.flush(completed)
            if self.bar is not None:
                self.bar.update(completed - self.bar.n)
                self.bar.set_postfix(loss=f"{self.history.host['loss'][completed - 1]:.4g}")
        interval = reporting.checkpoint_interval
        if self.checkpoint_path is not None and interval is not None and \
                completed % interval == 0 and not last:
            self._save()
        if reporting.callback is not None:
            reporting.callback(Progress(completed, total, full_resolution(self.stage,
                                                                          self.params),
                                        self.history.elapsed(), self.stage.level))

    def _save(self) -> None:
        self.history.flush(self.completed)
        self.stage.optimiser.save(self.checkpoint_path, self.completed, self.history.host,
                                  self.fingerprint, self.nonfinite_total(), self.stage.level,
                                  self.tables.arrays())

    def finish(self) -> FitResult:
        """Write the fitted maps into the scene, save and write outputs; the result."""
        if self.bar is not None:
            self.bar.close()
        dr.eval()
        self.history.flush(self.completed)
        final = full_resolution(self.stage, self.params)
        for p in self.params:
            dr.eval(final[p.name])
            p.map.data = final[p.name]
        history, nonfinite = self.history.upto(self.completed), self.nonfinite_total()
        out, o = self.reporting.output_dir, self.optimisation
        if out is not None:
            self._save()
            record = {"diffenv_fit": self.fingerprint, "iterations_completed": self.completed,
                      "iterations_requested": o.iterations, "interrupted": not self.finished,
                      "resumed_from": self.resumed_from, "level": self.stage.level,
                      "nonfinite_gradients_replaced": nonfinite}
            write_outputs(out, self.scene, self.params, final, self.views, history, record, o,
                          self.reporting.comparison and self.finished)
        return FitResult(final, *(history[k] for k in ("loss", "data", "smoothness", "lr",
                                                       "time")),
                         iterations=self.completed, level_ends=self.plan.ends,
                         unseen=dict(self.stage.unseen), resumed_from=self.resumed_from,
                         nonfinite_gradients=nonfinite, output_dir=out)
