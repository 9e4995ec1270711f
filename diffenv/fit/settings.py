"""The checked keyword arguments of :func:`diffenv.fit.fit`, grouped by what they decide.

:class:`Optimisation` holds what determines the fit's numbers (the loss, sampling, seeds, the
learning-rate schedule (:mod:`diffenv.fit.schedule`), the resolution levels
(:mod:`diffenv.fit.pyramid`), the coverage floor (:mod:`diffenv.fit.coverage`) and prior
(:mod:`diffenv.fit.prior`), Adam's betas, the iterates' average); it is part of the
checkpoint fingerprint, so a resume with other values is refused.
:class:`Reporting` holds what is written and shown (output folder, checkpoint and logging
intervals, progress bar, callback, comparison image); it may change between an interrupted
fit and its resume.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from .. import _checks
from .loss import LOSSES
from .schedule import check_schedule

__all__ = ["Optimisation", "Reporting"]


@dataclass(frozen=True)
class Optimisation:
    """Loss, sampling and optimiser settings (see :func:`diffenv.fit.fit` for each)."""

    iterations: int
    loss: str
    spp: int
    seed: int
    views_per_iteration: int | None
    schedule: str | Callable[[int], float]
    beta_1: float
    beta_2: float
    jitter: bool
    decorrelate: bool              # True only with jitter: two renders per view
    levels: Any                    # "auto", a count or iteration fractions (pyramid.LevelPlan)
    coverage_floor: float | None   # None: no coverage scaling (coverage.step_scales)
    coverage_prior: float | None = None   # diffusion rate of the prior (prior.py); None: off
    average: float | None = None   # β of the iterates' moving average (checkpoint.Optimiser)

    @classmethod
    def checked(cls, owner: str, iterations, loss, spp, seed, views_per_iteration, schedule,
                beta_1, beta_2, jitter, decorrelate, levels="auto",
                coverage_floor=None, coverage_prior=None, average=None) -> "Optimisation":
        if average is not None:
            average = _checks.real(owner, "average", average, minimum=0, maximum=1,
                                   open_max=True)
            average = average if average > 0 else None
        if coverage_prior is not None:
            coverage_prior = _checks.real(owner, "coverage_prior", coverage_prior, minimum=0,
                                          maximum=1)
            # Without jitter the gradients hold no sampling noise to walk weak texels: the
            # prior would only bias them (diffenv/fit/prior.py).
            coverage_prior = coverage_prior if coverage_prior > 0 and jitter else None
        if coverage_floor is not None:
            coverage_floor = _checks.real(owner, "coverage_floor", coverage_floor, minimum=0,
                                          maximum=1)
        if isinstance(levels, (list, tuple)):
            levels = tuple(levels)
        return cls(_checks.count(owner, "iterations", iterations),
                   _checks.choice(owner, "loss", loss, LOSSES),
                   _checks.count(owner, "spp", spp), _checks.seed(owner, seed),
                   None if views_per_iteration is None else
                   _checks.count(owner, "views_per_iteration", views_per_iteration),
                   check_schedule(owner, schedule),
                   _checks.real(owner, "beta_1", beta_1, minimum=0, maximum=1, open_max=True),
                   _checks.real(owner, "beta_2", beta_2, minimum=0, maximum=1, open_max=True),
                   bool(jitter), bool(decorrelate and jitter), levels, coverage_floor,
                   coverage_prior, average)


@dataclass(frozen=True)
class Reporting:
    """Outputs, checkpoints, logging and callbacks (see :func:`diffenv.fit.fit` for each)."""

    output_dir: Path | None
    checkpoint_interval: int | None
    log_interval: int
    resume: bool
    progress: bool
    callback: Callable | None
    comparison: bool

    @classmethod
    def checked(cls, owner: str, output_dir, checkpoint_interval, log_interval, resume,
                progress, callback, comparison) -> "Reporting":
        log_interval = _checks.count(owner, "log_interval", log_interval)
        if checkpoint_interval is not None:
            checkpoint_interval = _checks.count(owner, "checkpoint_interval",
                                                checkpoint_interval)
        if resume and output_dir is None:
            raise ValueError(f"{owner}: resume=True needs output_dir (where checkpoint.npz is)")
        if callback is not None and not callable(callback):
            raise TypeError(f"{owner}: callback must be callable, got {type(callback).__name__}")
        return cls(None if output_dir is None else Path(output_dir), checkpoint_interval,
                   log_interval, bool(resume), bool(progress), callback, bool(comparison))
