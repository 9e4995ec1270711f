"""The optimiser and its checkpoints: the only code that touches Adam's state.

:class:`Optimiser` wraps ``dr.opt.Adam`` (Dr.Jit 1.5, ``drjit/opt.py``) over the fitted
parameters' θ. Learning rates are Python floats that Dr.Jit turns into opaque arrays, and the
step count is an opaque array too, so an iteration's kernels are compiled once and replayed.
A step is atomic: interrupted inside (e.g. Ctrl-C), the moments are put back as they were, so
a checkpoint never holds a half-updated state.

``checkpoint.npz`` holds the layout version, the completed iteration count, the resolution
level (:mod:`diffenv.fit.pyramid`) the state belongs to, the number of non-finite gradient
entries replaced so far, the fit's fingerprint (JSON), the histories and, per parameter i,
``p<i>_theta`` (at that level's shape), Adam's moments ``p<i>_m``, ``p<i>_v`` and step count
``p<i>_t``, the average of its iterates ``p<i>_average`` (with ``average``) and the count
of averaged steps; with a fitted environment, the snapshot its light techniques are built from
(``light_tables``, :mod:`diffenv.fit.light_tables`). A resume is refused when the
fingerprint (every setting that changes the fit's numbers: parameters, initial values,
targets, loss, sampling, schedule, levels, coverage floor and prior, betas, bounds)
differs, naming what changed.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np

from ..io import atomic_write
from .history import KEYS
from .params import Bounds, Parameter
from .pyramid import LevelPlan
from .settings import Optimisation
from .targets import View

__all__ = ["CHECKPOINT_NAME", "CHECKPOINT_VERSION", "Checkpoint", "Optimiser", "fingerprint",
           "load_checkpoint"]

CHECKPOINT_NAME = "checkpoint.npz"
#: Version of the checkpoint layout (bumped when it changes; old checkpoints are refused).
CHECKPOINT_VERSION = 3


def _digest(array: np.ndarray) -> str:
    """A short hash of an array's bytes (the fingerprint's record of a large array)."""
    return hashlib.sha256(array.tobytes()).hexdigest()[:16]


def fingerprint(params: list[Parameter], views: list[View], optimisation: Optimisation,
                bounds: Bounds, plan: LevelPlan) -> dict:
    """Every setting that changes the fit's numbers, as JSON-serialisable values."""
    o = optimisation
    held = {} if all(p.fixed is None for p in params) else {"fixed": [
        None if p.fixed is None else _digest(np.packbits(p.fixed)) for p in params]}
    return {**held,
        "params": [p.name for p in params], "shapes": [list(p.shape) for p in params],
        "parameterization": [p.parameterization for p in params],
        "lr": [p.lr for p in params],
        "smoothness": [list(p.smoothness) if p.smoothness else None for p in params],
        # a start fitted by a fit of its own differs in the last bits on a resume: its name
        "initial": [p.start_label or _digest(p.initial) for p in params],
        "targets": [v.digest() for v in views], "cameras": [v.camera for v in views],
        "light_angles": [v.light_angle for v in views],
        "lights": [repr(v.lights) for v in views], "loss": o.loss, "spp": o.spp,
        "seed": o.seed, "views_per_iteration": o.views_per_iteration,
        "schedule": o.schedule if isinstance(o.schedule, str) else "callable",
        "iterations": o.iterations if o.schedule != "constant" or plan.count > 1 else None,
        "levels": plan.describe(), "coverage_floor": o.coverage_floor,
        "coverage_prior": o.coverage_prior, "average": o.average,
        "betas": [o.beta_1, o.beta_2],
        "radiance_range": [bounds.radiance_min, bounds.radiance_max], "jitter": o.jitter,
        "decorrelate": o.decorrelate, "height_bound": bounds.height_bound,
    }


@dataclass(frozen=True)
class Checkpoint:
    """A loaded ``checkpoint.npz`` whose fingerprint matched."""

    iteration: int
    level: int
    nonfinite: int
    history: dict                  # key -> float64 array of ``iteration`` entries
    arrays: dict                   # every stored array, by name


class Optimiser:
    """Adam over the θ of ``params``, started from their initial values or from ``start``
    (θ by name, e.g. the upsampled θ of a coarser level), and a moving average of its
    iterates.

    ``average`` (β in [0, 1), or None: none) keeps ā ← β_u·ā + (1 − β_u)·θ after every step,
    β_u = min(β, (1 + u)/(10 + u)) at the fit's u-th step (the iterate averaging of Polyak &
    Juditsky 1992, "Acceleration of stochastic approximation by averaging", in the
    exponential form and with the warm-up of TensorFlow's ``tf.train.ExponentialMovingAverage``
    ``num_updates``: early iterates are not held back by the start). A stochastic gradient
    leaves θ walking around its optimum with an amplitude ∝ lr; ā averages that walk away.
    ``updates`` continues the count of a previous level (whose ā, upsampled, is ``start``).
    """

    def __init__(self, params: list[Parameter], beta_1: float, beta_2: float,
                 start: dict | None = None, average: float | None = None, updates: int = 0):
        self.params = params
        self._adam = dr.opt.Adam(lr=params[0].lr, beta_1=beta_1, beta_2=beta_2)
        self._factor = dr.opaque(mi.Float, 1.0)
        self.average, self.updates = average, updates
        self._average = {}
        for p in params:
            value = p.initial if start is None else start[p.name]
            self._adam[p.name] = mi.TensorXf(value)
            if average is not None:
                self._average[p.name] = mi.TensorXf(value)

    def set_learning_rate(self, factor: float) -> float:
        """Set every parameter's lr to its own times ``factor``; returns the first one's."""
        self._adam.set_learning_rate({p.name: p.lr * factor for p in self.params})
        self._factor = dr.opaque(mi.Float, factor)
        return self.params[0].lr * factor

    def thetas(self) -> dict:
        """The current θ of every parameter (grad-enabled: gradients flow into the step)."""
        return {p.name: self._adam[p.name] for p in self.params}

    def averaged(self) -> dict:
        """The θ the fit reports: the average of the iterates (the iterate itself without
        ``average``), detached."""
        if self.average is None:
            return {name: dr.detach(theta) for name, theta in self.thetas().items()}
        return dict(self._average)

    def step(self, scales: dict | None = None, diffusion: dict | None = None) -> None:
        """One Adam step and the projection of every θ onto its box, evaluated; atomic.

        ``scales`` (name -> tensor of θ's shape, or None) scales each entry's step:
        θ ← θ + s·(θ_Adam − θ), so s = 0 holds an entry exactly (:mod:`diffenv.fit.coverage`);
        then ``diffusion`` (name -> :class:`diffenv.fit.prior.Diffusion`, or None) takes the
        prior's step at the current schedule factor.
        """
        saved = dict(self._adam.state)
        scales = scales or {}
        before = {name: dr.detach(self._adam[name]) for name, s in scales.items()
                  if s is not None}
        try:
            self._adam.step(eval=False)
            for p in self.params:
                theta = self._adam[p.name]
                if p.name in before:
                    old = before[p.name]
                    theta = old + scales[p.name] * (dr.detach(theta) - old)
                prior = (diffusion or {}).get(p.name)
                if prior is not None:
                    theta = prior.apply(dr.detach(theta), self._factor, p.lr)
                self._adam[p.name] = p.project(theta)
            averages = self._averaged_step()
            # scheduled, so evaluated with the step: a lazy average would chain every step's
            # expression onto the last (a graph, and a kernel, that grows with the fit)
            dr.schedule(list(averages.values()))
            dr.eval()
        except BaseException:
            self._adam.state.clear()
            self._adam.state.update(saved)
            raise
        self._average.update(averages)
        self.updates += 1

    def _averaged_step(self) -> dict:
        """The averages after the step just taken (class docstring); {} without."""
        if self.average is None:
            return {}
        u = self.updates
        # opaque: a literal would compile new kernels on every step
        beta = dr.opaque(mi.Float, min(self.average, (1 + u) / (10 + u)))
        return {name: dr.detach(a + (1 - beta) * (dr.detach(self._adam[name]) - a))
                for name, a in self._average.items()}

    def _moments(self, name: str):
        """(t, m, v) of one parameter; the layout of Dr.Jit 1.5's ``Adam._reset``."""
        entry = self._adam.state[name]
        extra = entry[3] if len(entry) == 4 else None
        if not (isinstance(extra, tuple) and len(extra) == 4):
            raise RuntimeError(f"fit(): unexpected dr.opt.Adam state layout (Dr.Jit "
                               f"{dr.__version__}); checkpoints need drjit 1.5's "
                               f"(t, m, v, v_max)")
        return extra[0], extra[1], extra[2]

    def save(self, path: Path, completed: int, history: dict, fingerprint: dict,
             nonfinite: int, level: int = 0, extra: dict | None = None) -> None:
        """Write ``checkpoint.npz`` (module docstring) atomically; ``extra``: more named
        arrays (the light tables' snapshot, :mod:`diffenv.fit.light_tables`)."""
        arrays = {"version": np.array(CHECKPOINT_VERSION), "iteration": np.array(completed),
                  "level": np.array(level), "nonfinite": np.array(nonfinite),
                  "fingerprint": np.array(json.dumps(fingerprint, sort_keys=True)),
                  **(extra or {})}
        for key in KEYS:
            arrays[f"history_{key}"] = np.asarray(history[key][:completed], dtype=np.float64)
        for index, param in enumerate(self.params):
            t, m, v = self._moments(param.name)
            arrays[f"p{index}_theta"] = np.asarray(self._adam[param.name].numpy(), np.float32)
            arrays[f"p{index}_m"] = np.asarray(m.numpy(), np.float32)
            arrays[f"p{index}_v"] = np.asarray(v.numpy(), np.float32)
            arrays[f"p{index}_t"] = np.array(int(np.asarray(t.numpy()).ravel()[0]))
            if self.average is not None:
                arrays[f"p{index}_average"] = np.asarray(self._average[param.name].numpy(),
                                                         np.float32)
        arrays["average_updates"] = np.array(self.updates)
        with atomic_write(path, "wb") as stream:
            np.savez(stream, **arrays)

    def restore(self, checkpoint: Checkpoint) -> None:
        """Put θ, the moments and the step counts of ``checkpoint`` back."""
        for index, param in enumerate(self.params):
            stored = checkpoint.arrays
            self._adam[param.name] = mi.TensorXf(stored[f"p{index}_theta"].reshape(param.shape))
            self._moments(param.name)                      # validates the layout
            value, promoted, lr, _ = self._adam.state[param.name]
            m_array, v_array = mi.Float(stored[f"p{index}_m"]), mi.Float(stored[f"p{index}_v"])
            dr.make_opaque(m_array, v_array)
            step = dr.uint32_array_t(mi.Float)(int(stored[f"p{index}_t"]))
            self._adam.state[param.name] = (value, promoted, lr,
                                            (step, m_array, v_array, None))
            if self.average is not None:
                self._average[param.name] = mi.TensorXf(
                    stored[f"p{index}_average"].reshape(param.shape))
        self.updates = int(checkpoint.arrays["average_updates"])


def load_checkpoint(owner: str, path: Path, fingerprint: dict, iterations: int) -> Checkpoint:
    """Read ``path``; refuse another layout version, changed settings or a later iteration.

    Raises:
        ValueError: unreadable file, other layout version, fingerprint mismatch (naming every
            changed setting), or a checkpoint beyond ``iterations``.
    """
    try:
        with np.load(path, allow_pickle=False) as data:
            stored = {k: data[k] for k in data.files}
    except (OSError, ValueError) as error:
        raise ValueError(f"{owner}: cannot read checkpoint '{path}': {error}") from None
    if int(stored.get("version", -1)) != CHECKPOINT_VERSION:
        raise ValueError(f"{owner}: checkpoint '{path}' has layout version "
                         f"{stored.get('version')}, this diffenv writes {CHECKPOINT_VERSION}")
    old = json.loads(str(stored["fingerprint"]))
    differing = sorted(k for k in set(old) | set(fingerprint) if old.get(k) != fingerprint.get(k))
    if differing:
        detail = "; ".join(f"{k}: checkpoint {old.get(k)!r}, now {fingerprint.get(k)!r}"
                           for k in differing)
        raise ValueError(f"{owner}: cannot resume from '{path}': the fit's settings changed "
                         f"({detail}); use a new output_dir or resume=False")
    iteration = int(stored["iteration"])
    if iteration > iterations:
        raise ValueError(f"{owner}: the checkpoint is at iteration {iteration}, beyond "
                         f"iterations={iterations}")
    return Checkpoint(iteration, int(stored["level"]), int(stored["nonfinite"]),
                      {key: stored[f"history_{key}"] for key in KEYS}, stored)
