"""Inverse rendering: fit environment maps and height maps to target images by gradient descent.

:func:`fit` renders the scene with :func:`diffenv.render.render` for each target's camera (and,
optionally, its own lights or light angle), compares with the target, back-propagates through
Dr.Jit's AD into the chosen map tensors and takes an Adam step (``dr.opt.Adam``,
drjit@v1.5.0:drjit/opt.py; conventions.md §6.2). Every other map of the scene is held fixed and
not grad-tracked (its tensor is swapped for a detached copy during the fit).

Parameters and their parameterisation
-------------------------------------
Parameters are named ``"environment"`` (the scene's environment map: cube, lat-long, sphere or
cylinder) or ``"objects.<i>.bump"`` (object i's height map or normal map).

* Environments default to **log radiance**: Adam optimises θ and the map holds exp(θ), so
  radiance is positive by construction and one Adam step (≈ lr in θ, whatever the gradient's
  size, Kingma & Ba 2015 §2.1) changes radiance by a *relative* amount: a sky of 0.1 and a sun
  of 1e5 converge at the same rate. θ is projected onto [log radiance_min, log radiance_max]
  after every step. ``parameterization="linear"`` optimises radiance itself, projected onto
  [0, radiance_max] (non-negativity by clamping), as a Mitsuba user would with ``envmap.data``.
* Height maps are optimised linearly (heights are signed), projected onto ±``height_bound``;
  normal maps linearly in their encoded [0, 1] range (Mitsuba's ``normalmap`` encoding).
  Only height *differences* are observable: fitted heights are defined up to a constant.

Loss
----
Per target, with mask weights w, target weight c, x the render and y the target, the
mask-weighted mean over pixels and channels, ``c · Σ w·ρ(x, y) / Σ w``, of

* ``"l2"``: (x − y)²;  ``"l1"``: |x − y|;
* ``"relative"``: (x − y)² / (y² + 0.01), the relative MSE of HDR denoising (Lehtinen et al.
  2018, "Noise2Noise", §4: denominator 0.01 keeps dark pixels from dominating);
* ``"log"``: (log(1 + x) − log(1 + y))², which compresses the sun of an HDR target.

The data term is the mean over the views used in an iteration. An optional smoothness term
(per parameter, on the optimised variable θ, so on log radiance for log-parameterised
environments) is added: ``"tv"``, Charbonnier-smoothed total variation
mean(sqrt(Δ² + 1e-8)) over horizontal and vertical neighbour differences Δ within each 2-D slice
of the tensor (each cube face, each channel), or ``"laplacian"``, mean(Δ²) (the Dirichlet
energy, whose gradient is the discrete Laplacian). Cube-face seams are not regularised.

NaN and Inf never reach the parameters
--------------------------------------
1. Before every step the gradient is sanitised: non-finite entries become 0 and the rest are
   clamped to ±1e18, so that the squared gradient in Adam's second moment stays finite in
   float32 (1e36 < 3.4e38) and m/sqrt(v) cannot become inf/inf.
2. Adam's step is bounded by ≈ lr per entry for any finite gradient, and after each step every
   parameter is projected onto its finite box with ``dr.fmax``/``dr.fmin``, which also map a
   NaN to the lower bound (Dr.Jit 1.5: fmin/fmax suppress NaN, conventions.md §6.4).
3. The log parameterisation keeps radiance in [radiance_min, radiance_max] (exp of a bounded
   θ), so renders and losses stay finite even for a 1e6 sun.
The number of non-finite gradient entries replaced is counted on the device and reported
(``FitResult.nonfinite_gradients``, metadata.json).

Kernel reuse and host syncs
---------------------------
The learning rate (a Python float passed to ``set_learning_rate``) becomes an opaque array in
Dr.Jit's ``_LRCache``; render seeds and Adam's step count are opaque inputs too, so an
iteration's kernels are compiled once and replayed. Inside the loop nothing is read back to the
host except at logging iterations (every ``log_interval``) and checkpoints: each iteration's
loss is scattered into a device buffer, read in one transfer when logging. Wall time per
iteration is taken on the host after the step's kernels were launched; it is exact (synchronised)
at every logging iteration and the host submission time in between.

Decorrelated gradients
----------------------
With jittered samples each view is rendered *twice* per iteration, as Mitsuba's ``mi.render``
does with ``seed`` and ``seed_grad`` (mitsuba3@v3.9.1:src/python/python/util.py ``render``,
which refuses seed_grad == seed "to ensure unbiased gradient computation"): a primal image x₁
(no AD) gives the loss value and ρ'(x₁), an independent image x₂ carries the derivative, so
the step follows ρ'(x₁)·∂x₂/∂θ. For L2 its expectation is exactly the gradient of
(E x − y)² (x₁, x₂ independent). Back-propagating ρ through the *same* samples instead gives
the gradient of E[(x − y)²] = (E x − y)² + Var x (DERIVED): the fit also minimises the
render's per-pixel variance and converges to a map flattened across every edge that a pixel
footprint straddles. Measured on the lat-long peer study (experiments/results/
fit_envmap_peer.md: 16×32 texels, 6 views, spp 1): at the true map the seed-averaged gradient
is 13× larger with shared samples than with decorrelated ones (whose remainder is seed noise,
the size of Mitsuba prb's); the shared-sample fit ends at a lower per-sample loss than the
truth itself. ``decorrelate=False`` restores the shared, cheaper, biased estimator; with
``jitter=False`` the samples are deterministic and one render is used.

Seeds and views
---------------
Iteration k renders view j with seed hash(seed, k, j) (decorrelated across iterations and
views) and its primal image with hash(seed, k, j, "primal"). With ``views_per_iteration = m``
an iteration uses m distinct targets drawn by
``numpy.random.default_rng([seed, k])``: the choice depends only on (seed, k), so a resumed fit
draws the same views as an uninterrupted one.

Outputs (``output_dir``; every file written atomically, diffenv.io)
------------------------------------------------------------------
``<param>.exr`` (cube maps as a horizontal cross, :meth:`CubeMap.to_cross`; height maps
single-channel) and ``<param>.npy`` (the exact tensor, reusable as ``init``), ``loss.csv``
(iteration, loss, data, smoothness, lr, wall time), ``loss.png``, ``comparison.png``
(target | fit | error per target), ``metadata.json`` and ``checkpoint.npz`` (parameters, Adam's
moments and step counts, the loss history), written every ``checkpoint_interval`` iterations,
at the end, and when the fit is interrupted (Ctrl-C: the ``finally`` clause saves before the
``KeyboardInterrupt`` propagates). ``resume=True`` continues from ``checkpoint.npz``.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import drjit as dr
import mitsuba as mi
import numpy as np

__all__ = ["fit", "Target", "FitResult", "Progress", "resolve_parameter", "texel_coverage",
           "decorrelated", "guard_gradient",
           "add_fit_subparser", "fit_command", "LOSSES", "SMOOTHNESS", "PARAMETERIZATIONS",
           "SCHEDULES", "CHECKPOINT_NAME"]

LOSSES = ("l2", "l1", "relative", "log")
SMOOTHNESS = ("tv", "laplacian")
PARAMETERIZATIONS = ("auto", "log", "linear")
SCHEDULES = ("constant", "cosine", "exponential")
CHECKPOINT_NAME = "checkpoint.npz"

#: Relative-MSE denominator offset (Noise2Noise §4).
RELATIVE_EPSILON = 0.01
#: Charbonnier smoothing of |Δ| in the TV term (keeps its gradient finite at Δ = 0).
TV_EPSILON = 1e-8
#: Gradient entries are clamped to ±GRADIENT_LIMIT: its square (1e36) is finite in float32.
GRADIENT_LIMIT = 1e18
#: Final learning rate of the exponential schedule, as a fraction of the initial one.
EXPONENTIAL_FINAL_FRACTION = 0.01
#: Version of the checkpoint layout (bumped when it changes; old checkpoints are refused).
CHECKPOINT_VERSION = 1


# ------------------------------------------------------------------------------------------
#  Public data types
# ------------------------------------------------------------------------------------------

@dataclass
class Target:
    """One target image and how it was taken.

    Args:
        image: ``[H, W, 3]`` linear radiance (numpy array, ``mi.TensorXf``), or an image file
            (EXR, PNG, JPEG; read linear by :func:`diffenv.io.read_image`).
        camera (int | None): index into ``scene.cameras``; ``None`` = the target's position
            in the list passed to :func:`fit`.
        light_angle (float | None): render with every light rotated about +y by this angle
            (degrees; the seed's rotating light, ``render(light_angle=...)``).
        lights (list | None): render with this light list instead of ``scene.lights``.
        mask: optional per-pixel weights ``[H, W]``, ``[H, W, 1]`` or ``[H, W, 3]`` (bool or
            float >= 0; 0 excludes a pixel), array or image file.
        weight (float): multiplies this target's loss (> 0).
    """

    image: Any
    camera: int | None = None
    light_angle: float | None = None
    lights: list | None = None
    mask: Any = None
    weight: float = 1.0


@dataclass
class Progress:
    """What a ``callback`` receives after every completed iteration.

    ``loss`` is the iteration's total loss as a width-1 device array (reading it is a host
    sync, which is the callback's choice); ``params`` maps each name to the map tensor now in
    the scene (radiance for environments, heights for height maps).
    """

    iteration: int
    loss: Any
    params: dict
    elapsed: float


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
        wall_times (numpy.ndarray): seconds since the fit started (a resumed fit continues the
            clock of the interrupted one) after each iteration.
        iterations (int): completed iterations.
        resumed_from (int | None): iteration the fit resumed from.
        nonfinite_gradients (int): gradient entries the guard replaced (module docstring).
        output_dir (Path | None): where the outputs were written.
    """

    params: dict
    losses: np.ndarray
    data_losses: np.ndarray
    smoothness_losses: np.ndarray
    learning_rates: np.ndarray
    wall_times: np.ndarray
    iterations: int
    resumed_from: int | None = None
    nonfinite_gradients: int = 0
    output_dir: Path | None = None


# ------------------------------------------------------------------------------------------
#  Parameters
# ------------------------------------------------------------------------------------------

def resolve_parameter(scene, name: str):
    """The map object named ``name`` in ``scene`` and its kind.

    Args:
        scene (diffenv.scene.Scene): the scene.
        name (str): ``"environment"`` or ``"objects.<i>.bump"``.

    Returns:
        tuple: ``(map, kind)`` with kind ``"environment"``, ``"height"`` or ``"normal"``.

    Raises:
        ValueError: unknown name, index out of range, or no map there.
    """
    from .maps import EnvironmentMap
    from .shading.bump import HeightMap, NormalMap

    owner = "fit()"
    allowed = _parameter_names(scene)
    hint = f"available in this scene: {', '.join(allowed) or 'none'}"
    if name == "environment":
        if not isinstance(scene.environment, EnvironmentMap):
            raise ValueError(f"{owner}: parameter 'environment': the scene has no environment "
                             f"map; {hint}")
        return scene.environment, "environment"
    parts = name.split(".") if isinstance(name, str) else []
    if len(parts) == 3 and parts[0] == "objects" and parts[2] == "bump" and parts[1].isdigit():
        index = int(parts[1])
        if index >= len(scene.objects):
            raise ValueError(f"{owner}: parameter {name!r}: object index {index} out of range "
                             f"(the scene has {len(scene.objects)} objects); {hint}")
        bump = scene.objects[index].bump
        if isinstance(bump, HeightMap):
            return bump, "height"
        if isinstance(bump, NormalMap):
            return bump, "normal"
        raise ValueError(f"{owner}: parameter {name!r}: object {index} has no bump map; {hint}")
    raise ValueError(f"{owner}: unknown parameter name {name!r}; names are 'environment' and "
                     f"'objects.<i>.bump'; {hint}")


def _parameter_names(scene) -> list[str]:
    names = ["environment"] if scene.environment is not None else []
    names += [f"objects.{i}.bump" for i, obj in enumerate(scene.objects)
              if getattr(obj, "bump", None) is not None]
    return names


@dataclass
class _Parameter:
    name: str
    map: Any
    kind: str
    parameterization: str
    low: float
    high: float
    lr: float
    smoothness: tuple | None
    shape: tuple
    initial: np.ndarray            # θ at iteration 0 (float32, the tensor's shape)
    pairs: tuple | None = None     # (first, second) neighbour indices for the smoothness term

    def value(self, theta: mi.TensorXf) -> mi.TensorXf:
        """The map tensor of the optimised variable θ."""
        if self.parameterization == "log":
            return dr.exp(theta)
        return theta

    def project(self, theta: mi.TensorXf) -> mi.TensorXf:
        # fmax/fmin (not dr.clip): they also map NaN to a bound (module docstring, guard 2).
        return dr.fmin(dr.fmax(theta, self.low), self.high)


def _per_parameter(owner: str, argument: str, value, names: list[str], check) -> dict:
    """``value`` for every parameter, or a dict by name (unknown names are refused)."""
    if isinstance(value, dict):
        unknown = sorted(set(value) - set(names))
        if unknown:
            raise ValueError(f"{owner}: {argument} names unknown parameter(s) {unknown}; the "
                             f"fitted parameters are {names}")
        missing = [n for n in names if n not in value]
        if missing and "default" not in value:
            raise ValueError(f"{owner}: {argument} has no entry for {missing}")
        return {n: check(n, value.get(n, value.get("default"))) for n in names}
    return {n: check(n, value) for n in names}


def _positive_float(owner: str, name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) or \
            not math.isfinite(float(value)) or float(value) <= 0:
        raise ValueError(f"{owner}: {name} must be a finite number > 0, got {value!r}")
    return float(value)


def _int_at_least(owner: str, name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{owner}: {name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _read_init_file(owner: str, name: str, path: Path, kind: str, shape: tuple) -> np.ndarray:
    from . import io
    if not path.is_file():
        raise FileNotFoundError(f"{owner}: init file for {name!r} not found: '{path}'")
    if path.suffix.lower() == ".npy":
        array = np.load(path)
    else:
        array = io.read_image(path, linear=(kind == "environment"))
        if len(shape) == 4 and array.ndim == 3 and array.shape[0] * 4 == array.shape[1] * 3:
            from .maps import CubeMap          # a horizontal cross: cut out the faces
            array = np.asarray(CubeMap.from_cross(array[..., :shape[-1]]).faces())
        if kind == "height":
            array = array[..., 0] if len(shape) == 2 else array[..., :1]
        else:
            array = array[..., :shape[-1]]
    return np.asarray(array, dtype=np.float32)


def _initial_value(owner: str, name: str, init, kind: str, current: mi.TensorXf) -> np.ndarray:
    """The map tensor (radiance / heights) to start from, as numpy."""
    shape = tuple(current.shape)
    if isinstance(init, str) and init == "scene":
        array = np.asarray(current.numpy(), dtype=np.float32).reshape(shape)
    elif isinstance(init, (int, float, np.number)) and not isinstance(init, bool):
        if not math.isfinite(float(init)):
            raise ValueError(f"{owner}: init for {name!r} must be finite, got {init!r}")
        array = np.full(shape, float(init), dtype=np.float32)
    elif isinstance(init, (str, Path)):
        array = _read_init_file(owner, name, Path(init), kind, shape)
    elif isinstance(init, (np.ndarray, mi.TensorXf)):
        array = np.asarray(init.numpy() if isinstance(init, mi.TensorXf) else init,
                           dtype=np.float32)
    else:
        raise TypeError(f"{owner}: init for {name!r} must be 'scene', a number, a file path or "
                        f"an array, got {type(init).__name__}")
    if array.shape != shape:
        if array.size == int(np.prod(shape)) and kind == "height":
            array = array.reshape(shape)       # [H, W] vs [H, W, 1]
        else:
            raise ValueError(f"{owner}: init for {name!r} has shape {list(array.shape)}, the "
                             f"map's data has shape {list(shape)}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{owner}: init for {name!r} holds NaN or Inf values")
    return array


def _neighbour_pairs(shape: tuple) -> tuple[mi.UInt32, mi.UInt32]:
    """Flat indices of horizontally and vertically adjacent entries within each 2-D slice.

    The tensor is seen as a stack of [H, W] images (leading dims stacked; the last axis is the
    channel, except for 2-D height maps whose last two axes are H and W).
    """
    if len(shape) == 2:
        shape = shape + (1,)
    height, width, channels = shape[-3], shape[-2], shape[-1]
    slices = int(np.prod(shape[:-3], dtype=np.int64)) if len(shape) > 3 else 1
    index = np.arange(slices * height * width * channels, dtype=np.uint32).reshape(
        slices, height, width, channels)
    first = [index[:, :, :-1].ravel(), index[:, :-1, :].ravel()]
    second = [index[:, :, 1:].ravel(), index[:, 1:, :].ravel()]
    return mi.UInt32(np.concatenate(first)), mi.UInt32(np.concatenate(second))


def _smoothness_term(param: _Parameter, theta: mi.TensorXf):
    kind, weight = param.smoothness
    first, second = param.pairs
    flat = theta.array
    delta = dr.gather(mi.Float, flat, first) - dr.gather(mi.Float, flat, second)
    if kind == "tv":
        penalty = dr.sqrt(dr.square(delta) + TV_EPSILON)
    else:
        penalty = dr.square(delta)
    return dr.mean(penalty) * weight


def _check_smoothness(owner: str, name: str, value):
    if value is None:
        return None
    if isinstance(value, str):
        value = (value, 1.0)
    if not isinstance(value, (tuple, list)) or len(value) != 2 or value[0] not in SMOOTHNESS:
        raise ValueError(f"{owner}: smoothness for {name!r} must be None or (kind, weight) with "
                         f"kind in {SMOOTHNESS}, got {value!r}")
    weight = value[1]
    if isinstance(weight, bool) or not isinstance(weight, (int, float)) or \
            not math.isfinite(weight) or weight < 0:
        raise ValueError(f"{owner}: smoothness weight for {name!r} must be a finite number "
                         f">= 0, got {weight!r}")
    return (value[0], float(weight))


def _build_parameters(owner, scene, names, lr, init, parameterization, smoothness,
                      radiance_range, height_bound) -> list[_Parameter]:
    if isinstance(names, str):
        names = [names]
    names = list(names)
    if not names:
        raise ValueError(f"{owner}: params must name at least one parameter; available: "
                         f"{', '.join(_parameter_names(scene)) or 'none'}")
    if len(set(names)) != len(names):
        raise ValueError(f"{owner}: params lists a parameter twice: {names}")
    resolved = {n: resolve_parameter(scene, n) for n in names}
    rates = _per_parameter(owner, "lr", lr, names,
                           lambda n, v: _positive_float(owner, f"lr for {n!r}", v))
    inits = _per_parameter(owner, "init", init, names, lambda n, v: v)
    smooth = _per_parameter(owner, "smoothness", smoothness, names,
                            lambda n, v: _check_smoothness(owner, n, v))

    def check_parameterization(n, v):
        if v not in PARAMETERIZATIONS:
            raise ValueError(f"{owner}: parameterization for {n!r} must be one of "
                             f"{PARAMETERIZATIONS}, got {v!r}")
        kind = resolved[n][1]
        if v == "log" and kind != "environment":
            raise ValueError(f"{owner}: parameterization 'log' is for environments; {n!r} is a "
                             f"{kind} map (heights are signed): use 'linear' or 'auto'")
        return ("log" if kind == "environment" else "linear") if v == "auto" else v

    parameterizations = _per_parameter(owner, "parameterization", parameterization, names,
                                       check_parameterization)
    r_min, r_max = radiance_range
    if not (0 < r_min < r_max < math.inf):
        raise ValueError(f"{owner}: radiance_range must be (min, max) with 0 < min < max < inf, "
                         f"got {radiance_range!r}")
    height_bound = _positive_float(owner, "height_bound", height_bound)

    params = []
    for n in names:
        obj, kind = resolved[n]
        value = _initial_value(owner, n, inits[n], kind, obj.data)
        mode = parameterizations[n]
        if kind == "environment":
            low, high = (math.log(r_min), math.log(r_max)) if mode == "log" else (0.0, r_max)
        elif kind == "height":
            low, high = -height_bound, height_bound
        else:
            low, high = 0.0, 1.0
        theta = np.log(np.maximum(value, r_min)) if mode == "log" else value
        theta = np.clip(theta, low, high).astype(np.float32)
        param = _Parameter(n, obj, kind, mode, low, high, rates[n], smooth[n],
                           tuple(obj.data.shape), theta)
        if param.smoothness is not None and param.smoothness[1] > 0:
            param.pairs = _neighbour_pairs(param.shape)
        else:
            param.smoothness = None
        params.append(param)
    return params


# ------------------------------------------------------------------------------------------
#  Targets
# ------------------------------------------------------------------------------------------

@dataclass
class _View:
    camera: int
    light_angle: float | None
    lights: list | None
    target: mi.Float               # flat [H·W·3], evaluated
    mask: mi.Float | None          # flat per-entry mask weights (None: all 1)
    inv_norm: mi.Float             # opaque weight / Σ mask
    shape: tuple
    digest: str


def _as_image(owner: str, what: str, value, linear: bool = True) -> np.ndarray:
    from . import io
    if isinstance(value, (str, Path)):
        path = Path(value)
        if not path.is_file():
            raise FileNotFoundError(f"{owner}: {what} file not found: '{path}'")
        return io.read_image(path, linear=linear)
    if isinstance(value, mi.TensorXf):
        return np.asarray(value.numpy(), dtype=np.float32).reshape(tuple(value.shape))
    if dr.is_array_v(value):
        raise TypeError(f"{owner}: {what} must be an mi.TensorXf, numpy array or file path, "
                        f"got {type(value).__name__}")
    return np.asarray(value)


def _build_views(owner: str, scene, targets, loss: str) -> list[_View]:
    if isinstance(targets, (str, Path, np.ndarray, mi.TensorXf, Target)):
        targets = [targets]
    targets = list(targets)
    if not targets:
        raise ValueError(f"{owner}: targets is empty; give one image per camera (or Target "
                         f"objects)")
    views = []
    for index, item in enumerate(targets):
        spec = item if isinstance(item, Target) else Target(item)
        what = f"targets[{index}]"
        camera = index if spec.camera is None else spec.camera
        if isinstance(camera, bool) or not isinstance(camera, (int, np.integer)) or \
                not 0 <= camera < len(scene.cameras):
            raise ValueError(f"{owner}: {what} is for camera {camera!r}, but the scene has "
                             f"{len(scene.cameras)} camera(s) (indices 0..{len(scene.cameras) - 1});"
                             f" pass Target(image, camera=i) to map targets to cameras")
        camera = int(camera)
        view = scene.cameras[camera]
        expected = (int(view.height), int(view.width), 3)
        image = _as_image(owner, what, spec.image)
        if not np.issubdtype(image.dtype, np.floating):
            raise TypeError(f"{owner}: {what} must hold floats (linear radiance), got dtype "
                            f"{image.dtype}")
        if image.ndim == 3 and image.shape[2] == 4:
            image = image[..., :3]        # alpha is coverage, not radiance
        if image.shape != expected:
            raise ValueError(f"{owner}: {what} has shape {list(image.shape)}, but camera "
                             f"{camera} renders [H, W, 3] = {list(expected)}")
        if not np.all(np.isfinite(image)):
            bad = int(np.count_nonzero(~np.isfinite(image)))
            raise ValueError(f"{owner}: {what} holds {bad} NaN/Inf values; mask them out "
                             f"(Target(mask=...)) and replace them by finite numbers")
        if loss == "log" and np.any(image < 0):
            raise ValueError(f"{owner}: {what} has negative values; loss='log' needs "
                             f"non-negative radiance")
        weight = _positive_float(owner, f"{what}.weight", spec.weight)
        mask = np.ones(expected, dtype=np.float32)
        if spec.mask is not None:
            given = _as_image(owner, f"{what}.mask", spec.mask, linear=False).astype(np.float32)
            if given.ndim == 3 and given.shape[2] in (1, 4):
                given = given[..., :1]
            if given.ndim == 2:
                given = given[..., None]
            if given.ndim != 3 or given.shape[:2] != expected[:2] or given.shape[2] not in (1, 3):
                raise ValueError(f"{owner}: {what}.mask has shape {list(given.shape)}; expected "
                                 f"[{expected[0]}, {expected[1]}] (or with 1 or 3 channels)")
            if not np.all(np.isfinite(given)) or np.any(given < 0):
                raise ValueError(f"{owner}: {what}.mask must be finite and >= 0")
            mask = np.ascontiguousarray(np.broadcast_to(given, expected), dtype=np.float32)
        total = float(mask.sum(dtype=np.float64))
        if total <= 0:
            raise ValueError(f"{owner}: {what}.mask excludes every pixel")
        light_angle = spec.light_angle
        if light_angle is not None and (isinstance(light_angle, bool) or
                                        not math.isfinite(float(light_angle))):
            raise ValueError(f"{owner}: {what}.light_angle must be a finite number of degrees, "
                             f"got {light_angle!r}")
        digest = hashlib.sha256(image.astype(np.float32).tobytes() + mask.tobytes() +
                                repr(weight).encode()).hexdigest()[:16]
        target = mi.Float(np.ascontiguousarray(image, dtype=np.float32).ravel())
        # The loss is weight · Σ mask·ρ / Σ mask; an all-ones mask is left out of the kernel.
        flat_mask = None if np.all(mask == 1) else mi.Float(mask.ravel())
        inv_norm = dr.opaque(mi.Float, weight / total)
        dr.eval(target, flat_mask)
        views.append(_View(camera, None if light_angle is None else float(light_angle),
                           spec.lights, target, flat_mask, inv_norm, expected, digest))
    return views


def _data_term(loss: str, image: mi.TensorXf, view: _View):
    x, y = image.array, view.target
    if loss == "l2":
        residual = dr.square(x - y)
    elif loss == "l1":
        residual = dr.abs(x - y)
    elif loss == "relative":
        residual = dr.square(x - y) / (dr.square(y) + RELATIVE_EPSILON)
    else:
        residual = dr.square(dr.log(1 + dr.fmax(x, 0)) - dr.log(1 + y))
    if view.mask is not None:
        residual = residual * view.mask
    return dr.sum(residual) * view.inv_norm


class _Lights:
    """Temporarily replace ``scene.lights`` (a target with its own light set)."""

    def __init__(self, scene, lights):
        self.scene, self.lights = scene, lights

    def __enter__(self):
        self.saved = self.scene.lights
        if self.lights is not None:
            self.scene.lights = self.lights

    def __exit__(self, *exc):
        self.scene.lights = self.saved


# ------------------------------------------------------------------------------------------
#  Schedules, seeds, Adam state
# ------------------------------------------------------------------------------------------

def guard_gradient(theta: mi.TensorXf) -> mi.UInt32:
    """Sanitise the gradient of ``theta`` in place (module docstring, guard 1).

    Non-finite entries become 0; finite ones are clamped to ±:data:`GRADIENT_LIMIT`. Returns the
    number of non-finite entries replaced, as a width-1 device array (no host sync).
    """
    grad = dr.grad(theta)
    finite = dr.isfinite(grad)
    count = mi.UInt32(dr.count(~finite.array))
    grad = dr.select(finite, grad, 0)
    dr.set_grad(theta, dr.fmin(dr.fmax(grad, -GRADIENT_LIMIT), GRADIENT_LIMIT))
    return count


def _schedule_factor(schedule, iteration: int, iterations: int) -> float:
    if callable(schedule):
        factor = float(schedule(iteration))
        if not math.isfinite(factor) or factor < 0:
            raise ValueError(f"fit(): schedule({iteration}) returned {factor!r}; it must return a "
                             f"finite factor >= 0")
        return factor
    progress = iteration / max(iterations, 1)
    if schedule == "cosine":
        return 0.5 * (1 + math.cos(math.pi * progress))
    if schedule == "exponential":
        return EXPONENTIAL_FINAL_FRACTION ** progress
    return 1.0


def _render_seed(seed: int, iteration: int, view: int, stream: str = "") -> int:
    """A 31-bit seed per (fit seed, iteration, view, stream): SHA-256, so no two share a
    pattern. ``stream`` separates the gradient render ("") from the primal one ("primal")."""
    digest = hashlib.sha256(f"diffenv-fit:{seed}:{iteration}:{view}{stream}".encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFFFFFF


def decorrelated(gradient_image: mi.TensorXf, primal_image: mi.TensorXf) -> mi.TensorXf:
    """An image whose *value* is ``primal_image`` and whose *derivative* is that of
    ``gradient_image`` (module docstring, "Decorrelated gradients").

    A loss ρ of the result back-propagates ρ'(primal)·∂gradient_image/∂θ: the value of
    ``gradient_image − detach(gradient_image)`` is exactly 0, its derivative that of the image.

    Args:
        gradient_image (mi.TensorXf): a render with AD (its samples carry the derivative).
        primal_image (mi.TensorXf): an independent render of the same view (detached here).

    Returns:
        mi.TensorXf: same shape as the inputs.
    """
    return dr.detach(primal_image) + (gradient_image - dr.detach(gradient_image))


def _views_of_iteration(count: int, per_iteration: int | None, seed: int, iteration: int):
    if per_iteration is None or per_iteration >= count:
        return list(range(count))
    rng = np.random.default_rng([seed, iteration])
    return sorted(int(i) for i in rng.choice(count, size=per_iteration, replace=False))


def _adam_state(opt, name: str):
    """(t, m, v) of one parameter; the layout of drjit@v1.5.0 ``Adam._reset``."""
    entry = opt.state[name]
    extra = entry[3] if len(entry) == 4 else None
    if not (isinstance(extra, tuple) and len(extra) == 4):
        raise RuntimeError(f"fit(): unexpected dr.opt.Adam state layout (Dr.Jit "
                           f"{dr.__version__}); checkpoints need drjit 1.5's (t, m, v, v_max)")
    return extra[0], extra[1], extra[2]


def _restore_adam(opt, name: str, theta: mi.TensorXf, t: int, m: np.ndarray, v: np.ndarray):
    opt[name] = theta
    _adam_state(opt, name)                      # validates the layout
    value, promoted, lr, _ = opt.state[name]
    m_array, v_array = mi.Float(m), mi.Float(v)
    dr.make_opaque(m_array, v_array)
    step = dr.uint32_array_t(mi.Float)(int(t))
    opt.state[name] = (value, promoted, lr, (step, m_array, v_array, None))


# ------------------------------------------------------------------------------------------
#  Outputs
# ------------------------------------------------------------------------------------------

def _file_stem(name: str) -> str:
    return name.replace(".", "_")


def _map_image(param: _Parameter, value: np.ndarray) -> np.ndarray:
    if param.kind == "environment" and len(param.shape) == 4:
        from .maps import CubeMap
        return CubeMap(value).to_cross()
    if value.ndim == 2:
        return value[..., None]
    return value


def _tonemap(image: np.ndarray, scale: float) -> np.ndarray:
    from .io import linear_to_srgb
    return np.clip(linear_to_srgb(np.clip(image * scale, 0, None)), 0, 1)


def _comparison(targets: list[np.ndarray], fits: list[np.ndarray]) -> np.ndarray:
    """Rows of target | fit | |error| (tone mapped by the target's 99th percentile)."""
    rows = []
    for target, fitted in zip(targets, fits):
        scale = 1.0 / max(float(np.percentile(target, 99)), 1e-6)
        error = np.abs(fitted - target).mean(axis=2, keepdims=True).repeat(3, axis=2)
        rows.append(np.concatenate([_tonemap(target, scale), _tonemap(fitted, scale),
                                    _tonemap(error, scale)], axis=1))
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows]
    return np.concatenate(rows, axis=0).astype(np.float32)


def _write_plot(path: Path, history: dict) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .io import write_figure
    iterations = np.arange(1, len(history["loss"]) + 1)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for axis, x, label in ((axes[0], iterations, "iteration"),
                           (axes[1], history["time"], "wall time (s)")):
        axis.semilogy(x, np.maximum(history["loss"], 1e-30), label="total")
        if np.any(history["smoothness"] > 0):
            axis.semilogy(x, np.maximum(history["data"], 1e-30), label="data", alpha=0.7)
            axis.semilogy(x, np.maximum(history["smoothness"], 1e-30), label="smoothness",
                          alpha=0.7)
            axis.legend()
        axis.set_xlabel(label)
        axis.set_ylabel("loss")
        axis.grid(True, alpha=0.3)
    write_figure(path, fig, dpi=100)


def _write_csv(path: Path, history: dict) -> None:
    from .io import atomic_write
    with atomic_write(path, newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(["iteration", "loss", "data", "smoothness", "lr", "wall_time_s"])
        for i in range(len(history["loss"])):
            writer.writerow([i + 1, f"{history['loss'][i]:.9g}", f"{history['data'][i]:.9g}",
                             f"{history['smoothness'][i]:.9g}", f"{history['lr'][i]:.9g}",
                             f"{history['time'][i]:.6f}"])


def _save_checkpoint(path: Path, opt, params, completed: int, history: dict,
                     fingerprint: dict, nonfinite: int) -> None:
    from .io import atomic_write
    arrays = {"version": np.array(CHECKPOINT_VERSION), "iteration": np.array(completed),
              "nonfinite": np.array(nonfinite),
              "fingerprint": np.array(json.dumps(fingerprint, sort_keys=True))}
    for key in ("loss", "data", "smoothness", "lr", "time"):
        arrays[f"history_{key}"] = np.asarray(history[key][:completed], dtype=np.float64)
    for index, param in enumerate(params):
        t, m, v = _adam_state(opt, param.name)
        arrays[f"p{index}_theta"] = np.asarray(opt[param.name].numpy(), np.float32)
        arrays[f"p{index}_m"] = np.asarray(m.numpy(), np.float32)
        arrays[f"p{index}_v"] = np.asarray(v.numpy(), np.float32)
        arrays[f"p{index}_t"] = np.array(int(np.asarray(t.numpy()).ravel()[0]))
    with atomic_write(path, "wb") as stream:
        np.savez(stream, **arrays)


def _load_checkpoint(owner: str, path: Path, fingerprint: dict) -> dict:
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
    return stored


# ------------------------------------------------------------------------------------------
#  The fit
# ------------------------------------------------------------------------------------------

def fit(scene, targets, params=("environment",), iterations: int = 200, lr=0.05,
        loss: str = "l2", spp: int = 1, seed: int = 0, views_per_iteration: int | None = None,
        init="scene", parameterization="auto", smoothness=None, schedule="constant",
        radiance_range: tuple = (1e-6, 1e12), height_bound: float = 1e3,
        beta_1: float = 0.9, beta_2: float = 0.999, output_dir=None,
        checkpoint_interval: int | None = 100, log_interval: int = 10, resume: bool = False,
        progress: bool = False, callback: Callable[[Progress], None] | None = None,
        comparison: bool = True, jitter: bool = True, decorrelate: bool = True) -> FitResult:
    """Fit map tensors of ``scene`` so that its renders match ``targets`` (module docstring).

    Example::

        scene = load_scene("scenes/mirror_sphere.toml")
        result = fit(scene, ["target.exr"], params=["environment"], iterations=300, lr=0.05,
                     init=0.5, output_dir="out/fit")
        result.params["environment"]            # the fitted texels (also in scene.environment)

    Args:
        scene (diffenv.scene.Scene): the scene; fitted maps are written back into it.
        targets: a list with, per target, an image (``[H, W, 3]`` array / ``mi.TensorXf`` /
            file) for camera i = its position, or a :class:`Target` (camera, lights or light
            angle, mask, weight).
        params (str | Sequence[str]): names of the maps to fit ("environment",
            "objects.<i>.bump").
        iterations (int): total number of iterations (>= 1; with ``resume`` the count
            includes the iterations done before).
        lr (float | dict): Adam's learning rate (> 0), or one per parameter name.
        loss (str): "l2", "l1", "relative" or "log" (module docstring).
        spp (int): samples per pixel of each render.
        seed (int): base seed of render samples and view subsets (>= 0).
        views_per_iteration (int | None): targets rendered per iteration (a seeded random
            subset); None = all.
        init: start value per parameter (or a dict by name): "scene" (the map's current data),
            a number (constant radiance / height), a file (.npy of the exact tensor, or an
            image; cube maps as a horizontal cross) or an array.
        parameterization (str | dict): "auto" (log for environments, linear otherwise), "log"
            or "linear".
        smoothness: None or (``"tv"`` | ``"laplacian"``, weight), or a dict by name.
        schedule: "constant", "cosine" (to 0 at the end), "exponential" (to 1 % at the end) or
            a callable ``iteration -> factor`` multiplying every lr.
        radiance_range (tuple): (min, max) radiance of environment texels.
        height_bound (float): heights are kept within ±height_bound.
        beta_1, beta_2 (float): Adam's moment decay rates.
        output_dir (str | Path | None): where to write outputs (created); None = no files.
        checkpoint_interval (int | None): write ``checkpoint.npz`` every this many iterations
            (None: only at the end and on interruption). Needs ``output_dir``.
        log_interval (int): read losses back (one host sync) and update the progress bar every
            this many iterations.
        resume (bool): continue from ``output_dir/checkpoint.npz`` if it exists (its settings
            must match); without a checkpoint the fit starts from iteration 0.
        progress (bool): show a tqdm progress bar with the current loss (stderr).
        callback (callable | None): called with a :class:`Progress` after every iteration;
            it may raise (e.g. ``KeyboardInterrupt``): the state is saved first.
        comparison (bool): write ``comparison.png`` at the end (renders every target once).
        jitter (bool): jitter pixel samples (``render(jitter=...)``); False samples the strata
            centres, a noise-free loss for targets rendered the same way (tests).
        decorrelate (bool): with jitter, render the loss's primal image and the image that is
            differentiated with independent samples (module docstring, "Decorrelated
            gradients"): two renders per view, an unbiased gradient. False: one render,
            whose gradient is biased towards blurred maps at spp = 1.

    Returns:
        FitResult: fitted tensors and per-iteration histories.

    Raises:
        ValueError: unknown parameter name, target of the wrong size or not finite, lr <= 0,
            iterations < 1, unknown loss/schedule/smoothness, resume without output_dir or
            with changed settings. TypeError: wrong argument types. FileNotFoundError:
            missing target/init/mask file. KeyboardInterrupt: re-raised after saving.
    """
    from .render import render
    from .scene import Scene

    owner = "fit()"
    if not isinstance(scene, Scene):
        raise TypeError(f"{owner}: scene must be a diffenv.Scene, got {type(scene).__name__}")
    iterations = _int_at_least(owner, "iterations", iterations, 1)
    spp = _int_at_least(owner, "spp", spp, 1)
    seed = _int_at_least(owner, "seed", seed, 0)
    log_interval = _int_at_least(owner, "log_interval", log_interval, 1)
    if checkpoint_interval is not None:
        checkpoint_interval = _int_at_least(owner, "checkpoint_interval", checkpoint_interval, 1)
    if loss not in LOSSES:
        raise ValueError(f"{owner}: loss must be one of {LOSSES}, got {loss!r}")
    if not callable(schedule) and schedule not in SCHEDULES:
        raise ValueError(f"{owner}: schedule must be one of {SCHEDULES} or a callable, "
                         f"got {schedule!r}")
    for name, beta in (("beta_1", beta_1), ("beta_2", beta_2)):
        if isinstance(beta, bool) or not isinstance(beta, (int, float, np.integer, np.floating)) \
                or not 0 <= beta < 1:
            raise ValueError(f"{owner}: {name} must be in [0, 1), got {beta!r}")
    if resume and output_dir is None:
        raise ValueError(f"{owner}: resume=True needs output_dir (where checkpoint.npz is)")
    if callback is not None and not callable(callback):
        raise TypeError(f"{owner}: callback must be callable, got {type(callback).__name__}")

    params_list = _build_parameters(owner, scene, params, lr, init, parameterization,
                                    smoothness, radiance_range, height_bound)
    views = _build_views(owner, scene, targets, loss)
    if views_per_iteration is not None:
        views_per_iteration = _int_at_least(owner, "views_per_iteration",
                                            views_per_iteration, 1)
    out = None
    if output_dir is not None:
        out = Path(output_dir)
        out.mkdir(parents=True, exist_ok=True)

    fingerprint = {
        "params": [p.name for p in params_list], "shapes": [list(p.shape) for p in params_list],
        "parameterization": [p.parameterization for p in params_list],
        "lr": [p.lr for p in params_list],
        "smoothness": [list(p.smoothness) if p.smoothness else None for p in params_list],
        "initial": [hashlib.sha256(p.initial.tobytes()).hexdigest()[:16] for p in params_list],
        "targets": [v.digest for v in views], "cameras": [v.camera for v in views],
        "light_angles": [v.light_angle for v in views],
        "lights": [repr(v.lights) for v in views], "loss": loss, "spp": spp,
        "seed": seed, "views_per_iteration": views_per_iteration,
        "schedule": schedule if isinstance(schedule, str) else "callable",
        "iterations": iterations if schedule != "constant" else None,
        "betas": [beta_1, beta_2], "radiance_range": list(radiance_range), "jitter": jitter,
        "decorrelate": decorrelate and jitter,
        "height_bound": height_bound,
    }

    opt = dr.opt.Adam(lr=params_list[0].lr, beta_1=beta_1, beta_2=beta_2)
    for p in params_list:
        opt[p.name] = mi.TensorXf(p.initial)
    history = {k: np.zeros(iterations, dtype=np.float64)
               for k in ("loss", "data", "smoothness", "lr", "time")}
    start_iteration, time_offset, nonfinite_before = 0, 0.0, 0
    checkpoint_path = out / CHECKPOINT_NAME if out is not None else None
    resumed_from = None
    if resume and checkpoint_path.is_file():
        stored = _load_checkpoint(owner, checkpoint_path, fingerprint)
        start_iteration = int(stored["iteration"])
        if start_iteration > iterations:
            raise ValueError(f"{owner}: the checkpoint is at iteration {start_iteration}, beyond "
                             f"iterations={iterations}")
        for index, p in enumerate(params_list):
            _restore_adam(opt, p.name, mi.TensorXf(stored[f"p{index}_theta"].reshape(p.shape)),
                          int(stored[f"p{index}_t"]), stored[f"p{index}_m"],
                          stored[f"p{index}_v"])
        for key in history:
            history[key][:start_iteration] = stored[f"history_{key}"][:start_iteration]
        time_offset = float(history["time"][start_iteration - 1]) if start_iteration else 0.0
        nonfinite_before = int(stored["nonfinite"])
        resumed_from = start_iteration

    # Every other map is held fixed: detached copies for the duration of the fit.
    fitted = {id(p.map) for p in params_list}
    held = [(obj, obj.data) for obj in _all_maps(scene) if id(obj) not in fitted]
    for obj, data in held:
        obj.data = dr.detach(data)

    buffers = {k: dr.zeros(mi.Float, iterations) for k in ("loss", "data", "smoothness")}
    nonfinite = mi.UInt32(0)
    completed = start_iteration
    logged = start_iteration
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=iterations, initial=start_iteration, desc="fit", unit="it",
                   dynamic_ncols=True)
    clock = time.perf_counter()
    saved_state = None
    success = False

    def flush_history(upto: int):
        """Read the device loss buffers for iterations [logged, upto) (one host sync)."""
        nonlocal logged
        if upto <= logged:
            return
        for key, buffer in buffers.items():
            history[key][logged:upto] = np.asarray(buffer.numpy(), np.float64)[logged:upto]
        logged = upto

    try:
        for iteration in range(start_iteration, iterations):
            factor = _schedule_factor(schedule, iteration, iterations)
            opt.set_learning_rate({p.name: p.lr * factor for p in params_list})
            history["lr"][iteration] = params_list[0].lr * factor
            thetas = {p.name: opt[p.name] for p in params_list}
            for p in params_list:
                p.map.data = p.value(thetas[p.name])

            chosen = _views_of_iteration(len(views), views_per_iteration, seed, iteration)
            data = mi.Float(0.0)
            for j in chosen:
                view = views[j]
                with _Lights(scene, view.lights):
                    image = render(scene, spp=spp, seed=_render_seed(seed, iteration, j),
                                   camera=view.camera, light_angle=view.light_angle,
                                   jitter=jitter)
                    if decorrelate and jitter:
                        with dr.suspend_grad():
                            primal = render(scene, spp=spp,
                                            seed=_render_seed(seed, iteration, j, "primal"),
                                            camera=view.camera, light_angle=view.light_angle,
                                            jitter=True)
                        image = decorrelated(image, primal)
                data = data + _data_term(loss, image, view)
            data = data * (1.0 / len(chosen))
            regular = mi.Float(0.0)
            for p in params_list:
                if p.smoothness is not None:
                    regular = regular + _smoothness_term(p, thetas[p.name])
            total = data + regular
            dr.backward(total)

            for p in params_list:
                nonfinite = nonfinite + guard_gradient(thetas[p.name])
            index = dr.opaque(mi.UInt32, iteration)
            for key, value in (("loss", total), ("data", data), ("smoothness", regular)):
                dr.scatter(buffers[key], dr.detach(value), index)

            # An interruption inside the step must not leave half-updated moments behind.
            saved_state = dict(opt.state)
            opt.step(eval=False)
            for p in params_list:
                opt[p.name] = p.project(opt[p.name])
            dr.eval()
            saved_state = None
            completed = iteration + 1
            history["time"][iteration] = time_offset + time.perf_counter() - clock

            if completed % log_interval == 0 or completed == iterations:
                dr.sync_thread()
                history["time"][iteration] = time_offset + time.perf_counter() - clock
                flush_history(completed)
                if bar is not None:
                    bar.update(completed - bar.n)
                    bar.set_postfix(loss=f"{history['loss'][iteration]:.4g}")
            if checkpoint_path is not None and checkpoint_interval is not None and \
                    completed % checkpoint_interval == 0 and completed < iterations:
                flush_history(completed)
                _save_checkpoint(checkpoint_path, opt, params_list, completed, history,
                                 fingerprint, nonfinite_before + int(nonfinite.numpy()[0]))
            if callback is not None:
                # the maps *after* this iteration's step (p.map.data still holds the values
                # this iteration rendered with)
                callback(Progress(completed, dr.detach(total),
                                  {p.name: dr.detach(p.value(opt[p.name])) for p in params_list},
                                  time_offset + time.perf_counter() - clock))
        success = True
    finally:
        if bar is not None:
            bar.close()
        if saved_state is not None:
            opt.state.clear()
            opt.state.update(saved_state)
        dr.eval()
        flush_history(completed)
        nonfinite_total = nonfinite_before + int(nonfinite.numpy()[0])
        final = {}
        for p in params_list:
            value = dr.detach(p.value(opt[p.name]))
            dr.eval(value)
            final[p.name] = value
            p.map.data = value
        for obj, data in held:
            obj.data = data
        if out is not None:
            trimmed = {k: v[:completed] for k, v in history.items()}
            _save_checkpoint(checkpoint_path, opt, params_list, completed, history,
                             fingerprint, nonfinite_total)
            _write_outputs(out, scene, params_list, final, views, trimmed, fingerprint,
                           completed, iterations, resumed_from, nonfinite_total,
                           interrupted=not success, comparison=comparison and success,
                           spp=spp, seed=seed)
    return FitResult(final, *(history[k][:completed] for k in
                              ("loss", "data", "smoothness", "lr", "time")),
                     iterations=completed, resumed_from=resumed_from,
                     nonfinite_gradients=nonfinite_total, output_dir=out)


def _all_maps(scene) -> list:
    maps = [scene.environment] if scene.environment is not None else []
    return maps + [obj.bump for obj in scene.objects if getattr(obj, "bump", None) is not None]


def _write_outputs(out: Path, scene, params_list, final, views, history, fingerprint,
                   completed, iterations, resumed_from, nonfinite, interrupted, comparison,
                   spp, seed) -> None:
    from . import io
    from .render import render

    files = []
    for p in params_list:
        value = np.asarray(final[p.name].numpy(), np.float32).reshape(p.shape)
        stem = _file_stem(p.name)
        io.write_image(out / f"{stem}.exr", _map_image(p, value))
        with io.atomic_write(out / f"{stem}.npy", "wb") as stream:
            np.save(stream, value)
        files += [f"{stem}.exr", f"{stem}.npy"]
    _write_csv(out / "loss.csv", history)
    files.append("loss.csv")
    if completed > 0:
        _write_plot(out / "loss.png", history)
        files.append("loss.png")
    if comparison:
        targets, fits = [], []
        for j, view in enumerate(views[:8]):
            with _Lights(scene, view.lights):
                image = render(scene, spp=spp, seed=_render_seed(seed, iterations, j),
                               camera=view.camera, light_angle=view.light_angle)
            fits.append(np.asarray(image.numpy(), np.float32).reshape(view.shape))
            targets.append(np.asarray(view.target.numpy(), np.float32).reshape(view.shape))
        io.write_image(out / "comparison.png", _comparison(targets, fits), srgb=False)
        files.append("comparison.png")
    meta = {
        "diffenv_fit": fingerprint, "iterations_completed": completed,
        "iterations_requested": iterations, "interrupted": interrupted,
        "resumed_from": resumed_from, "nonfinite_gradients_replaced": nonfinite,
        "final_loss": float(history["loss"][-1]) if completed else None,
        "wall_time_s": float(history["time"][-1]) if completed else 0.0,
        "scene": scene.path, "variant": mi.variant(), "mitsuba": mi.__version__,
        "drjit": dr.__version__, "files": files + [CHECKPOINT_NAME, "metadata.json"],
    }
    io.write_json_atomic(out / "metadata.json", meta)


# ------------------------------------------------------------------------------------------
#  Coverage: which texels the views see
# ------------------------------------------------------------------------------------------

def texel_coverage(scene, name: str = "environment", cameras=None, spp: int = 4,
                   seed: int = 0, threshold: float = 0.0) -> np.ndarray:
    """Boolean mask (the map tensor's shape without channels) of texels that the cameras' renders
    depend on: the texels whose gradient of Σ image (one AD pass per camera, summed over
    channels) exceeds ``threshold`` times the largest one (0: any non-zero gradient).

    Args:
        scene (diffenv.scene.Scene): the scene.
        name (str): parameter name (see :func:`resolve_parameter`).
        cameras (Sequence[int] | None): camera indices (None: all).
        spp (int): samples per pixel of the probing renders.
        seed (int): their seed.
        threshold (float): relative gradient threshold in [0, 1), e.g. 0.05 for "seen by at
            least 5 % of the pixels that see the most-seen texel".
    """
    from .render import render

    obj, _ = resolve_parameter(scene, name)
    original = obj.data
    probe = mi.TensorXf(dr.detach(original))
    dr.enable_grad(probe)
    obj.data = probe
    try:
        total = mi.Float(0.0)
        for camera in (range(len(scene.cameras)) if cameras is None else cameras):
            total = total + dr.sum(render(scene, spp=spp, seed=seed, camera=camera).array)
        dr.backward(total)
        grad = np.asarray(dr.grad(probe).numpy(), np.float64).reshape(tuple(probe.shape))
    finally:
        obj.data = original
    if grad.ndim >= 3 and grad.shape[-1] in (1, 3) and len(obj.data.shape) != 2:
        grad = np.abs(grad).sum(axis=-1)
    grad = np.abs(grad)
    return grad > threshold * grad.max() if threshold > 0 else grad > 0


# ------------------------------------------------------------------------------------------
#  Command line: diffenv fit
# ------------------------------------------------------------------------------------------

def _parse_init(text: str):
    if text == "scene":
        return "scene"
    try:
        return float(text)
    except ValueError:
        return text


def _parse_smoothness(text: str):
    kind, _, weight = text.partition(":")
    try:
        return (kind, float(weight) if weight else 1.0)
    except ValueError:
        raise ValueError(f"diffenv fit: --smoothness must be KIND[:WEIGHT] with KIND in "
                         f"{SMOOTHNESS}, got {text!r}") from None


def add_fit_subparser(subparsers):
    """Register ``diffenv fit`` on an ``argparse`` subparsers object; returns the parser.

    ``diffenv fit SCENE --targets a.exr [b.exr ...] [--cameras I ...] [--light-angles DEG ...]
    [--masks m.png ...] --param environment [--param objects.0.bump] --iterations N --lr X
    [--loss l2|l1|relative|log] [--spp N] [--seed S] [--views K] [--init scene|VALUE|FILE]
    [--parameterization auto|log|linear] [--smoothness tv:1e-3] [--schedule constant|cosine|
    exponential] [--checkpoint-every N] [--log-every N] -o DIR [--resume] [--no-progress]
    [--shared-samples]``.
    The handler (``args.handler(args)``, :func:`fit_command`) returns the exit status.
    """
    parser = subparsers.add_parser("fit", help="fit an environment/height map to target images")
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
    parser.add_argument("--iterations", type=int, default=200)
    parser.add_argument("--lr", type=float, default=0.05)
    parser.add_argument("--loss", choices=LOSSES, default="l2")
    parser.add_argument("--spp", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--views", type=int, default=None, help="random views per iteration")
    parser.add_argument("--init", default="scene", help="scene | constant | file (.npy, .exr)")
    parser.add_argument("--parameterization", choices=PARAMETERIZATIONS, default="auto")
    parser.add_argument("--smoothness", default=None, help="tv[:WEIGHT] or laplacian[:WEIGHT]")
    parser.add_argument("--schedule", choices=SCHEDULES, default="constant")
    parser.add_argument("--checkpoint-every", type=int, default=100)
    parser.add_argument("--log-every", type=int, default=10)
    parser.add_argument("-o", "--output", required=True, help="output folder (created)")
    parser.add_argument("--resume", action="store_true", help="continue from the checkpoint")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--shared-samples", action="store_true",
                        help="one render per view for loss and gradient (cheaper, biased; "
                             "default: independent samples, fit(decorrelate=True))")
    parser.add_argument("--backend", choices=("llvm", "cuda"), default=None)
    parser.set_defaults(handler=fit_command)
    return parser


def fit_command(args) -> int:
    """Run ``diffenv fit`` from parsed arguments; returns 0, or 130 after Ctrl-C (saved).

    Bad input raises ValueError / FileNotFoundError / SceneError / ImageError for the CLI's
    one-line error report.
    """
    import sys

    import diffenv
    from .scene import load_scene

    if args.backend is not None:
        diffenv.set_backend(args.backend)
    if not Path(args.scene).is_file():
        raise FileNotFoundError(f"diffenv fit: scene file {args.scene!r} not found")
    scene = load_scene(args.scene)
    count = len(args.targets)
    for option, values in (("--cameras", args.cameras), ("--light-angles", args.light_angles),
                           ("--masks", args.masks)):
        if values is not None and len(values) != count:
            raise ValueError(f"diffenv fit: {option} needs one value per target ({count}), "
                             f"got {len(values)}")
    targets = [Target(path, camera=None if args.cameras is None else args.cameras[i],
                      light_angle=None if args.light_angles is None else args.light_angles[i],
                      mask=None if args.masks is None else args.masks[i])
               for i, path in enumerate(args.targets)]
    try:
        result = fit(scene, targets, params=args.param or ["environment"],
                     iterations=args.iterations, lr=args.lr, loss=args.loss, spp=args.spp,
                     seed=args.seed, views_per_iteration=args.views,
                     init=_parse_init(args.init), parameterization=args.parameterization,
                     smoothness=None if args.smoothness is None
                     else _parse_smoothness(args.smoothness),
                     schedule=args.schedule, output_dir=args.output,
                     checkpoint_interval=args.checkpoint_every, log_interval=args.log_every,
                     resume=args.resume, progress=not args.no_progress,
                     decorrelate=not args.shared_samples)
    except KeyboardInterrupt:
        print(f"diffenv fit: interrupted; state saved in {args.output} (continue with --resume)",
              file=sys.stderr)
        return 130
    final = f"{result.losses[-1]:.6g}" if len(result.losses) else "n/a"
    print(f"diffenv fit: {result.iterations} iterations, final loss {final}, "
          f"wrote {args.output}", file=sys.stderr)
    return 0
