"""One resolution level of a fit: its parameters, its optimiser and its texels' step scales.

A :class:`Stage` is built when a fit starts (or resumes) in a level and at every level
change (:mod:`diffenv.fit.pyramid`). Everything in it follows from the level's index, the
fitted parameters at full resolution and the previous stage's θ, so a resumed fit rebuilds
exactly the stage an uninterrupted one had:

* each parameter on the level's grid, with the level's initial θ: the fit's initial θ
  resampled onto it (box-filtered when coarser; the map's own at the last level);
* with a coverage floor or prior, the texels' information and the unseen texels
  (:func:`diffenv.fit.coverage.probe`), probed with every fitted map at that initial θ
  (so they do not depend on how far the fit has come), and from them the step scales
  (:func:`diffenv.fit.coverage.scales_of`) and the prior's step
  (:func:`diffenv.fit.prior.build_diffusion`);
* the optimiser: fresh Adam, started from the previous level's θ resampled onto this grid
  plus the detail of the initial θ that the previous grid could not hold (this level's
  initial θ minus the previous level's, resampled): a coarse level corrects the low
  frequencies of an informative start (``init="targets"``) and keeps its fine ones, and a
  constant start, which has no such detail, is resampled as it is; unseen texels start (and
  stay) at the level's initial θ;
* what it renders (:func:`rendered_value`): the level's map, or, with such detail, the
  full-resolution map of the level's θ upsampled plus the detail, so that the coarse level
  fits the map the fit returns (:func:`full_resolution`).
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from .checkpoint import Optimiser
from .coverage import probe, scales_of
from .params import Parameter
from .prior import build_diffusion
from .pyramid import LevelPlan, resample

__all__ = ["Stage", "build_stage", "full_resolution", "rendered_value", "DETAIL_TOLERANCE"]

#: Detail smaller than this share of the start's largest |θ| (plus 1) is the resampling's
#: float32 rounding of a constant (4 ulp), not detail.
DETAIL_TOLERANCE = 1e-5


@dataclass(frozen=True)
class Stage:
    """The state of a fit that changes with its level (replaced as a whole, never edited)."""

    level: int
    params: list[Parameter]
    optimiser: Optimiser
    scales: dict                   # name -> θ-shaped mi.TensorXf of step scales, or None
    unseen: dict                   # name -> bool mask (data shape without channels), or None
    diffusion: dict                # name -> prior.Diffusion, or None
    detail: dict                   # name -> full-resolution θ detail the level cannot hold
                                   # (mi.TensorXf), or None (none: a constant start)


def _broadcast(mask: np.ndarray, shape: tuple) -> np.ndarray:
    """A per-texel array (no channel axis) broadcast onto a data ``shape``."""
    extra = len(shape) - mask.ndim
    return np.broadcast_to(mask.reshape(mask.shape + (1,) * extra), shape)


def _level_parameters(full: list[Parameter], plan: LevelPlan, level: int) -> list[Parameter]:
    params = []
    for p, shape in zip(full, plan.shapes[level]):
        initial = p.initial if tuple(shape) == p.shape else \
            np.asarray(resample(p.map, p.initial, shape).numpy(), np.float32)
        params.append(p.at_shape(shape, initial))
    return params


def _coverage(held, params: list[Parameter], views, floor: float | None,
              prior: float | None):
    """Per name: the step scales (None without a floor or fixed texels), the unseen mask
    (None without floor and prior) and the prior's step (None without one). Fixed texels
    (``Parameter.fixed``) get the scale 0 and no prior, as unseen ones do."""
    names = [p.name for p in params]
    scales, unseen, diffusion = (dict.fromkeys(names) for _ in range(3))
    probing = None
    if floor is not None or prior is not None:
        probing = held.replace(parameters={p.name: p.value(mi.TensorXf(p.initial))
                                           for p in params})
    for p in params:
        held_still = np.zeros(p.shape[:-1], bool) if p.fixed is None else p.fixed
        scale = 1.0 - held_still
        if probing is not None:
            probes = probe(probing, p.name, views)
            info, hidden = probes.information, probes.unseen
            if floor is not None:
                scale = scale * scales_of(info, hidden, floor)
                unseen[p.name] = hidden
            if prior is not None:
                diffusion[p.name] = build_diffusion(p.map, p.shape, info, hidden | held_still,
                                                     prior, probes.contrast)
        if floor is not None or p.fixed is not None:
            scales[p.name] = mi.TensorXf(np.ascontiguousarray(_broadcast(scale, p.shape),
                                                              dtype=np.float32))
    return scales, unseen, diffusion


def build_stage(level: int, full: list[Parameter], plan: LevelPlan, held, views,
                optimisation, previous: Stage | None = None) -> Stage:
    """The stage of ``level`` (module docstring); ``previous`` is the stage it follows, or
    None when the fit starts (or resumes) there."""
    params = _level_parameters(full, plan, level)
    scales, unseen, diffusion = _coverage(held, params, views, optimisation.coverage_floor,
                                          optimisation.coverage_prior)
    start, updates = None, 0
    if previous is not None:
        thetas, updates = previous.optimiser.averaged(), previous.optimiser.updates
        start = {}
        for old, p in zip(previous.params, params):
            value = _upsampled(old, thetas[old.name], p.shape)
            value = value + _detail(p.initial, _upsampled(old, old.initial, p.shape))
            value = np.clip(value, p.low, p.high)
            if unseen[p.name] is not None:
                value = np.where(_broadcast(unseen[p.name], p.shape), p.initial, value)
            start[p.name] = value.astype(np.float32)
    optimiser = Optimiser(params, optimisation.beta_1, optimisation.beta_2, start,
                          optimisation.average, updates)
    detail = {}
    for p, f in zip(params, full):
        delta = 0 if p.shape == f.shape else _detail(f.initial,
                                                     _upsampled(p, p.initial, f.shape))
        detail[p.name] = mi.TensorXf(delta) if isinstance(delta, np.ndarray) else None
    return Stage(level, params, optimiser, scales, unseen, diffusion, detail)


def _detail(fine: np.ndarray, upsampled: np.ndarray):
    """``fine − upsampled``, or 0 where that is only the resampling's rounding (a constant
    start: the fit then runs exactly as from a start without detail)."""
    delta = fine - upsampled
    scale = 1.0 + float(np.max(np.abs(fine))) if fine.size else 1.0
    return delta if float(np.max(np.abs(delta), initial=0.0)) > DETAIL_TOLERANCE * scale \
        else 0


def rendered_value(stage: Stage, param: Parameter, full: Parameter, theta) -> mi.TensorXf:
    """The map a stage renders for ``param`` at θ: its own grid, or, where the start has
    detail the level cannot hold, the full-resolution map of θ upsampled plus that detail
    (differentiable in θ), so that a coarse level fits the low frequencies *of the map the
    fit returns*."""
    if stage.detail.get(param.name) is None:
        return param.value(theta)
    return full.value(_full_theta(stage, param, full, theta))


def _full_theta(stage: Stage, param: Parameter, full: Parameter, theta) -> mi.TensorXf:
    """θ of a coarser level on the full grid: upsampled, plus the start's detail if any."""
    theta = resample(full.map, theta, full.shape)
    detail = stage.detail[param.name]
    return theta if detail is None else dr.clip(theta + detail, full.low, full.high)


def _upsampled(param: Parameter, theta, shape: tuple) -> np.ndarray:
    """θ of ``param``'s level resampled onto ``shape`` (numpy, float32)."""
    return np.asarray(resample(param.map, theta, shape).numpy(), np.float32).reshape(shape)


def full_resolution(stage: Stage, full: list[Parameter]) -> dict:
    """The map tensor of every parameter at its full resolution (detached): the stage's θ
    (the average of its iterates, :class:`~.checkpoint.Optimiser`),
    resampled when the stage is a coarser level, plus the start's detail that level cannot
    hold (what the next level starts from, and what a fit stopped now returns)."""
    thetas, values = stage.optimiser.averaged(), {}
    for p, f in zip(stage.params, full):
        theta = thetas[p.name]
        if p.shape != f.shape:
            theta = _full_theta(stage, p, f, theta)
        values[p.name] = dr.detach(f.value(theta))
    return values
