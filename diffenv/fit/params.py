"""The fitted parameters: which map a name means, how it is parameterised, bounded and smoothed.

Parameters are named ``"environment"`` (the scene's environment map: cube, lat-long, sphere or
cylinder) or ``"objects.<i>.bump"`` (object i's height map or normal map).

* Environments default to **log radiance**: Adam optimises θ and the map holds exp(θ), so
  radiance is positive by construction and one Adam step (≈ lr in θ, whatever the gradient's
  size; Kingma & Ba 2015, "Adam", §2.1) changes radiance by a *relative* amount: a faint sky
  and a bright sun converge at the same rate. θ is projected onto
  [log radiance_min, log radiance_max] after every step. ``"linear"`` optimises radiance
  itself, projected onto [0, radiance_max], as a Mitsuba user would with ``envmap.data``.
* Height maps are optimised linearly (heights are signed), projected onto ±``height_bound``;
  normal maps linearly in their encoded [0, 1] range (Mitsuba's ``normalmap`` encoding).
  Only height *differences* are observable: fitted heights are defined up to a constant.

Projection uses ``dr.fmax``/``dr.fmin``, which also map a NaN to the lower bound
(docs/conventions.md), so every parameter stays finite and inside its box.

Smoothness (per parameter, on the optimised θ, so on log radiance for log environments):
``"tv"``, Charbonnier-smoothed total variation mean(sqrt(Δ² + 1e-8)) over horizontal and
vertical neighbour differences Δ within each 2-D slice of the tensor (each cube face, each
channel), or ``"laplacian"``, mean(Δ²) (the Dirichlet energy, whose gradient is the discrete
Laplacian). Cube-face seams are not regularised. Its weight is absolute, or, with
``smoothness_scale="targets"`` (:func:`scaled_smoothness`), relative to the data term of a
black render (for L2 the targets' mean square), so that the balance of data and prior does
not depend on the targets' brightness.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import drjit as dr
import mitsuba as mi
import numpy as np

from .. import _checks, io
from ..maps import CubeMap, EnvironmentMap
from ..scene import Scene
from ..shading.bump import HeightMap, NormalMap

__all__ = ["SMOOTHNESS", "PARAMETERIZATIONS", "TV_EPSILON", "Bounds", "Parameter",
           "resolve_parameter", "scene_maps", "check_names", "build_parameters", "smoothness_loss",
           "SMOOTHNESS_SCALES", "scaled_smoothness", "check_fixed", "is_sun",
           "grid_layout"]

SMOOTHNESS = ("tv", "laplacian")
PARAMETERIZATIONS = ("auto", "log", "linear")
#: Charbonnier smoothing of |Δ| in the TV term (keeps its gradient finite at Δ = 0).
TV_EPSILON = 1e-8


def scene_maps(scene) -> dict:
    """Every map of ``scene`` that could be fitted, by parameter name (in scene order)."""
    return {name: scene.parameter(name) for name in scene.parameter_names()}


def resolve_parameter(scene, name: str):
    """The map named ``name`` in ``scene`` (:meth:`diffenv.scene.Scene.parameter`) and its kind.

    Args:
        scene (diffenv.scene.Scene): the scene.
        name (str): ``"environment"`` or ``"objects.<i>.bump"``.

    Returns:
        tuple: ``(map, kind)`` with kind ``"environment"``, ``"height"`` or ``"normal"``.

    Raises:
        ValueError: unknown name, index out of range, or no map there (or a bump of a kind
            that cannot be fitted).
    """
    obj = scene.parameter(name)
    if isinstance(obj, EnvironmentMap):
        return obj, "environment"
    if isinstance(obj, HeightMap):
        return obj, "height"
    if isinstance(obj, NormalMap):
        return obj, "normal"
    raise ValueError(f"fit(): parameter {name!r} is a {type(obj).__name__}; fit() fits "
                     f"environment, height and normal maps")


@dataclass(frozen=True)
class Bounds:
    """The boxes parameters are projected onto: environment radiance and height magnitude."""

    radiance_min: float
    radiance_max: float
    height_bound: float

    @classmethod
    def checked(cls, owner: str, radiance_range, height_bound) -> "Bounds":
        low, high = _checks.vector(owner, "radiance_range", radiance_range, length=2)
        if not 0 < low < high:
            raise ValueError(f"{owner}: radiance_range must be (min, max) with 0 < min < max < "
                             f"inf, got {radiance_range!r}")
        return cls(float(low), float(high), _checks.positive(owner, "height_bound", height_bound))

    def box(self, kind: str, parameterization: str) -> tuple[float, float]:
        """(low, high) of θ for a map of ``kind`` in ``parameterization``."""
        if kind == "environment":
            if parameterization == "log":
                return math.log(self.radiance_min), math.log(self.radiance_max)
            return 0.0, self.radiance_max
        if kind == "height":
            return -self.height_bound, self.height_bound
        return 0.0, 1.0


@dataclass(frozen=True)
class Parameter:
    """One fitted map: its optimised variable θ, how θ maps to texels, its box and its lr."""

    name: str
    map: Any
    kind: str
    parameterization: str
    low: float
    high: float
    lr: float
    smoothness: tuple | None       # (kind, weight > 0) or None
    shape: tuple
    initial: np.ndarray            # θ at iteration 0 (float32, the tensor's shape)
    pairs: tuple | None = None     # (first, second) neighbour indices for the smoothness term
    fixed: np.ndarray | None = None  # texels held at their start (data shape, no channels)
    #: what the fingerprint records of the start: None (its hash), or a name for a start
    #: that is computed by a fit of its own and so is not bitwise reproducible ("sun")
    start_label: str | None = None

    def value(self, theta: mi.TensorXf) -> mi.TensorXf:
        """The map tensor of the optimised variable θ."""
        if self.parameterization == "log":
            return dr.exp(theta)
        return theta

    def project(self, theta: mi.TensorXf) -> mi.TensorXf:
        """θ clamped onto [low, high]; fmax/fmin (not dr.clip) also map NaN to a bound."""
        return dr.fmin(dr.fmax(theta, self.low), self.high)

    def at_shape(self, shape: tuple, initial: np.ndarray) -> "Parameter":
        """This parameter on another texel grid (a level of :mod:`diffenv.fit.pyramid`),
        starting from ``initial`` (θ of that shape, clipped onto the box)."""
        initial = np.clip(np.asarray(initial, np.float32).reshape(shape), self.low, self.high)
        return replace(self, shape=tuple(shape), initial=initial.astype(np.float32),
                       pairs=None if self.smoothness is None else _neighbour_pairs(shape))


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


def _read_init_file(owner: str, name: str, path: Path, kind: str, shape: tuple) -> np.ndarray:
    if not path.is_file():
        raise FileNotFoundError(f"{owner}: init file for {name!r} not found: '{path}'")
    if path.suffix.lower() == ".npy":
        return np.asarray(np.load(path), dtype=np.float32)
    array = io.read_image(path, linear=(kind == "environment"))
    if len(shape) == 4 and array.ndim == 3 and array.shape[0] * 4 == array.shape[1] * 3:
        array = np.asarray(CubeMap.from_cross(array[..., :shape[-1]]).faces())  # a cross
    if kind == "height":
        array = array[..., 0] if len(shape) == 2 else array[..., :1]
    else:
        array = array[..., :shape[-1]]
    return np.asarray(array, dtype=np.float32)


def _initial_value(owner: str, name: str, init, kind: str, current: mi.TensorXf,
                   from_targets=None, from_sun=None) -> np.ndarray:
    """The map tensor (radiance / heights) to start from, as numpy."""
    shape = tuple(current.shape)
    if isinstance(init, str) and init == "scene":
        array = np.asarray(current.numpy(), dtype=np.float32).reshape(shape)
    elif is_sun(init):
        if kind != "environment" or from_sun is None:
            raise ValueError(f"{owner}: init 'sun' (the sun fitted first, in its own cap) is "
                             f"for environment maps; {name!r} is a {kind} map")
        array = np.asarray(from_sun(name), dtype=np.float32).reshape(shape)
    elif isinstance(init, str) and init == "targets":
        if kind not in ("environment", "height") or from_targets is None:
            raise ValueError(f"{owner}: init 'targets' (back-projected targets, photometric "
                             f"stereo) is for environment and height maps; {name!r} is a "
                             f"{kind} map")
        array = np.asarray(from_targets(name), dtype=np.float32).reshape(shape)
    elif isinstance(init, (str, Path)):
        array = _read_init_file(owner, name, Path(init), kind, shape)
    elif isinstance(init, (np.ndarray, mi.TensorXf)):
        array = np.asarray(init.numpy() if isinstance(init, mi.TensorXf) else init,
                           dtype=np.float32)
    elif isinstance(init, (numbers.Real, np.number)):
        array = np.full(shape, _checks.real(owner, f"init for {name!r}", init), np.float32)
    else:
        raise TypeError(f"{owner}: init for {name!r} must be 'scene', 'targets', 'sun', a "
                        f"number, a file path or an array, got {type(init).__name__}")
    if array.shape != shape:
        if array.size == int(np.prod(shape)) and kind == "height":
            array = array.reshape(shape)       # [H, W] vs [H, W, 1]
        else:
            raise ValueError(f"{owner}: init for {name!r} has shape {list(array.shape)}, the "
                             f"map's data has shape {list(shape)}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{owner}: init for {name!r} holds NaN or Inf values")
    return array


def _check_smoothness(owner: str, name: str, value):
    if value is None:
        return None
    if isinstance(value, str):
        value = (value, 1.0)
    if not isinstance(value, (tuple, list)) or len(value) != 2 or value[0] not in SMOOTHNESS:
        raise ValueError(f"{owner}: smoothness for {name!r} must be None or (kind, weight) with "
                         f"kind in {SMOOTHNESS}, got {value!r}")
    weight = _checks.real(owner, f"smoothness weight for {name!r}", value[1], minimum=0)
    return (value[0], weight) if weight > 0 else None


def grid_layout(shape: tuple) -> tuple[tuple, int]:
    """((slices, H, W), channels) of a map's data shape: a stack of [H, W] images (leading
    dims stacked; the last axis is the channel, except for 2-D height maps [H, W])."""
    if len(shape) == 2:
        return (1, shape[0], shape[1]), 1
    if len(shape) == 3:
        return (1, shape[0], shape[1]), shape[2]
    return (int(np.prod(shape[:-3], dtype=np.int64)), shape[-3], shape[-2]), shape[-1]


def _neighbour_pairs(shape: tuple) -> tuple[mi.UInt32, mi.UInt32]:
    """Flat indices of horizontally and vertically adjacent entries within each 2-D slice
    (:func:`grid_layout`)."""
    (slices, height, width), channels = grid_layout(tuple(shape))
    index = np.arange(slices * height * width * channels, dtype=np.uint32).reshape(
        slices, height, width, channels)
    first = [index[:, :, :-1].ravel(), index[:, :-1, :].ravel()]
    second = [index[:, :, 1:].ravel(), index[:, 1:, :].ravel()]
    return mi.UInt32(np.concatenate(first)), mi.UInt32(np.concatenate(second))


def check_names(owner: str, scene, names) -> list[str]:
    """``names`` (a name or a sequence of names) as a list, checked: ``scene`` is a Scene, at
    least one name, none twice (each is resolved by :func:`resolve_parameter`)."""
    if not isinstance(scene, Scene):
        raise TypeError(f"{owner}: scene must be a diffenv.Scene, got {type(scene).__name__}")
    names = [names] if isinstance(names, str) else list(names)
    if not names:
        raise ValueError(f"{owner}: params must name at least one parameter; available: "
                         f"{', '.join(scene_maps(scene)) or 'none'}")
    if len(set(names)) != len(names):
        raise ValueError(f"{owner}: params lists a parameter twice: {names}")
    return names


def build_parameters(owner: str, scene, names, lr, init, parameterization, smoothness,
                     bounds: Bounds, from_targets=None, fixed=None,
                     from_sun=None) -> list[Parameter]:
    """The checked :class:`Parameter` of every name (each argument: a value or a dict by name).

    ``from_targets(name)`` gives the initial map of ``init="targets"``
    (:func:`diffenv.fit.coverage.backproject` for environments,
    :func:`diffenv.fit.photometric.photometric_heights` for height maps), ``from_sun(name)``
    that of ``init="sun"`` (:func:`diffenv.fit.sun.sun_start`); ``fixed``: None, or a mask of
    the texels to hold (:func:`check_fixed`).

    Raises:
        ValueError, TypeError, FileNotFoundError: see :func:`diffenv.fit.fit`.
    """
    names = check_names(owner, scene, names)
    resolved = {n: resolve_parameter(scene, n) for n in names}
    rates = _per_parameter(owner, "lr", lr, names,
                           lambda n, v: _checks.positive(owner, f"lr for {n!r}", v))
    inits = _per_parameter(owner, "init", init, names, lambda n, v: v)
    smooth = _per_parameter(owner, "smoothness", smoothness, names,
                            lambda n, v: _check_smoothness(owner, n, v))
    holds = _per_parameter(owner, "fixed", fixed, names,
                           lambda n, v: check_fixed(owner, n, v, resolved[n][0].data.shape))

    def check_parameterization(n, v):
        v = _checks.choice(owner, f"parameterization for {n!r}", v, PARAMETERIZATIONS)
        kind = resolved[n][1]
        if v == "log" and kind != "environment":
            raise ValueError(f"{owner}: parameterization 'log' is for environments; {n!r} is a "
                             f"{kind} map (heights are signed): use 'linear' or 'auto'")
        return ("log" if kind == "environment" else "linear") if v == "auto" else v

    modes = _per_parameter(owner, "parameterization", parameterization, names,
                           check_parameterization)
    params = []
    for n in names:
        obj, kind = resolved[n]
        value = _initial_value(owner, n, inits[n], kind, obj.data, from_targets, from_sun)
        low, high = bounds.box(kind, modes[n])
        theta = np.log(np.maximum(value, bounds.radiance_min)) if modes[n] == "log" else value
        shape = tuple(obj.data.shape)
        params.append(Parameter(n, obj, kind, modes[n], low, high, rates[n], smooth[n], shape,
                                np.clip(theta, low, high).astype(np.float32),
                                _neighbour_pairs(shape) if smooth[n] is not None else None,
                                holds[n], "sun" if is_sun(inits[n]) else None))
    return params


def is_sun(init) -> bool:
    """Whether an ``init`` value asks for the sun start (:mod:`diffenv.fit.sun`)."""
    return isinstance(init, str) and init == "sun"


def check_fixed(owner: str, name: str, mask, shape: tuple) -> np.ndarray | None:
    """``fixed`` for parameter ``name`` of data ``shape``: None, or a mask (bool, or numbers
    where nonzero holds) of the data's shape with or without its channel axis (channels
    must agree: a texel is held whole), as a bool array of the shape without channels."""
    if mask is None:
        return None
    if isinstance(mask, mi.TensorXf):
        mask = mask.numpy()
    try:
        array = np.asarray(mask)
    except (TypeError, ValueError) as error:
        raise TypeError(f"{owner}: fixed for {name!r} must be an array of the map's texels, "
                        f"got {type(mask).__name__}") from error
    spatial = tuple(shape[:-1])
    if array.dtype.kind not in "biuf":
        raise TypeError(f"{owner}: fixed for {name!r} must hold booleans or numbers, got "
                        f"dtype {array.dtype}")
    if array.shape == tuple(shape):
        held = array != 0
        if not np.all(held == held[..., :1]):
            raise ValueError(f"{owner}: fixed for {name!r} holds some channels of a texel and "
                             f"not others; a texel is held whole")
        return np.ascontiguousarray(held[..., 0])
    if array.shape != spatial:
        raise ValueError(f"{owner}: fixed for {name!r} has shape {list(array.shape)}; the "
                         f"map's texels are {list(spatial)} (or {list(shape)} with channels)")
    return np.ascontiguousarray(array != 0)


#: What a smoothness weight is relative to: nothing, or the data term of a black render.
SMOOTHNESS_SCALES = ("absolute", "targets")


def scaled_smoothness(params: list[Parameter], scale: float) -> list[Parameter]:
    """``params`` with every smoothness weight multiplied by ``scale`` (> 0): the data term
    of a black render for ``smoothness_scale="targets"``. Under L2 the data term of targets
    k·y is k² times that of y; a weight times k² keeps the whole loss k² times y's, which
    Adam's normalised steps do not see (Kingma & Ba 2015, §2.1: invariant to the gradient's
    scale), so a fit of k·y from k·x₀ (log radiance: θ₀ + log k) takes the same steps."""
    return [p if p.smoothness is None else
            replace(p, smoothness=(p.smoothness[0], p.smoothness[1] * scale)) for p in params]


def smoothness_loss(params: list[Parameter], thetas: dict) -> mi.Float:
    """The summed smoothness terms of ``params`` at θ = ``thetas[name]`` (module docstring)."""
    total = mi.Float(0.0)
    for param in params:
        if param.smoothness is None:
            continue
        kind, weight = param.smoothness
        first, second = param.pairs
        flat = thetas[param.name].array
        delta = dr.gather(mi.Float, flat, first) - dr.gather(mi.Float, flat, second)
        penalty = dr.sqrt(dr.square(delta) + TV_EPSILON) if kind == "tv" else dr.square(delta)
        total = total + dr.mean(penalty) * weight
    return total
