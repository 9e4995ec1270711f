"""Coarse-to-fine fitting: the resolution levels of a fit and the resampling between them.

A fit with L levels optimises every parameter first on its texel grid halved L − 1 times
(each spatial side divided by 2^(L−1), rounded, at least the map's minimum), then on the grid
halved L − 2 times, ..., and last at the map's own resolution. At a level change the optimised
variable θ (log radiance or heights, :mod:`diffenv.fit.params`) is resampled onto the finer
grid (plus the detail of the initial θ the coarser grid could not hold,
:mod:`diffenv.fit.stage`) and Adam starts afresh there, as Mitsuba's multi-resolution
tutorials do when they assign an upsampled tensor to the optimiser (Dr.Jit 1.5,
``drjit/opt.py``: a parameter of another shape resets its state). A coarse texel is seen by
many pixels, so its gradient is well determined and the low frequencies converge in few
steps; the fine levels only refine.

Resampling (:func:`resample`) follows each map's own texel convention, so the finer map
renders like the coarser one up to interpolation error:

* cube maps: the seamless bilinear lookup of :class:`~diffenv.maps.CubeMap` at the target's
  texel directions (across face edges; the corner rule keeps weights summing to 1);
* lat-long, cylinder and sphere maps, height and normal maps: bilinear interpolation in
  texture space with the map's axis conventions (lat-long rows align-corners, every other axis
  texel-centred; u, and both axes of bump maps, periodic; the rest clamped). Texture space,
  not directions, because a lat-long pole row is one direction for all its texels.

Upsampling interpolates (a constant stays constant, a smooth map is within bilinear
interpolation error); downsampling (the coarse levels' initial values) box-filters the
bilinear reconstruction with ⌈ratio⌉² taps per target texel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from .. import _checks
from ..maps import CubeMap, CylinderMap, LatLongMap, SphereMap
from ..maps import _sampling
from ..shading.bump import HeightMap, NormalMap

__all__ = ["AUTO_COARSEST", "AUTO_MAX_LEVELS", "MIN_LEVEL_ITERATIONS", "LevelPlan",
           "level_shape", "resample"]

#: "auto" halves a map while its shorter spatial side stays >= this many texels.
AUTO_COARSEST = 16
#: "auto" uses at most this many levels.
AUTO_MAX_LEVELS = 4
#: "auto" gives every level at least this many iterations (fewer levels otherwise).
MIN_LEVEL_ITERATIONS = 20

#: Texture-space axes (columns, rows) of the maps resampled in texture space: whether texel
#: centres sit at (i + ½)/n ("centred") or at i/(n − 1) ("corners"), and the wrap mode.
_AXES = {
    LatLongMap: (("centred", "repeat"), ("corners", "clamp")),
    CylinderMap: (("centred", "repeat"), ("centred", "clamp")),
    SphereMap: (("centred", "clamp"), ("centred", "clamp")),
    HeightMap: (("centred", "repeat"), ("centred", "repeat")),
    NormalMap: (("centred", "repeat"), ("centred", "repeat")),
}


def _spatial(map_obj, shape: tuple) -> tuple[int, ...]:
    """The spatial sides of a data shape: (N,) for cube maps, (H, W) otherwise."""
    return (shape[1],) if isinstance(map_obj, CubeMap) else (shape[0], shape[1])


def _layout(map_obj, shape: tuple) -> tuple:
    """What of a data shape is not a spatial side (the face count, the channels)."""
    return (shape[0],) + tuple(shape[3:]) if isinstance(map_obj, CubeMap) else tuple(shape[2:])


def _minimum_side(map_obj) -> int:
    # Below 3 rows Mitsuba's envmap pads a lat-long map (diffenv/maps/latlong.py), which the
    # align-corners rows of the texture-space resampling do not model.
    return 3 if isinstance(map_obj, LatLongMap) else 1


def level_shape(map_obj, shape: tuple, halvings: int) -> tuple:
    """``shape`` (a data shape of ``map_obj``'s kind) with every spatial side divided by
    2^halvings and rounded (sphere and cube maps stay square)."""
    sides = [max(1, int(round(side / 2 ** halvings))) for side in _spatial(map_obj, shape)]
    if isinstance(map_obj, CubeMap):
        return (6, sides[0], sides[0]) + tuple(shape[3:])
    return (sides[0], sides[1]) + tuple(shape[2:])


def _axis_coordinates(count: int, source: int, convention: str, taps: int) -> np.ndarray:
    """Source texel coordinates of ``taps`` evenly spaced points in each of ``count`` target
    texels along one axis (``[count, taps]``), for an axis of ``source`` texels."""
    offsets = (np.arange(taps) + 0.5) / taps - 0.5          # within a target texel, centred
    index = np.arange(count)[:, None] + offsets[None, :]
    if convention == "corners":
        position = np.clip(index / max(count - 1, 1), 0.0, 1.0)
        return position * (source - 1)
    return (index + 0.5) / count * source - 0.5


def _taps(source: int, target: int) -> int:
    return max(1, math.ceil(source / target - 1e-9))


def _texture_resample(map_obj, data: mi.TensorXf, shape: tuple) -> mi.TensorXf:
    (col_convention, col_wrap), (row_convention, row_wrap) = _AXES[type(map_obj)]
    src_h, src_w = int(data.shape[0]), int(data.shape[1])
    dst_h, dst_w = shape[0], shape[1]
    taps_y, taps_x = _taps(src_h, dst_h), _taps(src_w, dst_w)
    ys = _axis_coordinates(dst_h, src_h, row_convention, taps_y)     # [dst_h, taps_y]
    xs = _axis_coordinates(dst_w, src_w, col_convention, taps_x)     # [dst_w, taps_x]
    channels = 1 if len(data.shape) == 2 else int(data.shape[2])
    total = mi.Color3f(0)
    for a in range(taps_y):
        for b in range(taps_x):
            x, y = np.meshgrid(xs[:, b], ys[:, a])                 # row-major target texels
            total += _sampling.sample_2d(data, src_h, src_w, channels,
                                         mi.Float(x.ravel().astype(np.float32)),
                                         mi.Float(y.ravel().astype(np.float32)),
                                         "linear", col_wrap, row_wrap)
            # Evaluated per tap: unrolled into one kernel, the 8 × 8 taps of a 128 → 16 box
            # filter made ~5500 operations that LLVM compiled anew at every call (1.2 s,
            # no cache hit: measured with dr.kernel_history), the set-up of every
            # coarse-to-fine fit; one tap's small kernel is compiled once (0.01 s in all).
            dr.eval(total)
    total *= 1.0 / (taps_x * taps_y)
    return _tensor(total, channels, shape)


def _cube_resample(data: mi.TensorXf, shape: tuple) -> mi.TensorXf:
    channels = int(data.shape[3])
    source = CubeMap._derived(data, filter="linear")
    taps = _taps(int(data.shape[1]), shape[1])
    total = mi.Color3f(0)
    for a in range(taps):
        for b in range(taps):
            directions = CubeMap._texel_directions(shape, (b + 0.5) / taps, (a + 0.5) / taps)
            total += source.lookup(directions, assume_unit=True)
            dr.eval(total)     # one small kernel per tap (as _texture_resample)
    total *= 1.0 / (taps * taps)
    return _tensor(total, channels, shape)


def _tensor(colour: mi.Color3f, channels: int, shape: tuple) -> mi.TensorXf:
    flat = dr.ravel(colour) if channels == 3 else colour.x
    return mi.TensorXf(flat, shape=tuple(shape))


def resample(map_obj, data, shape: tuple) -> mi.TensorXf:
    """``data``, laid out like ``map_obj``'s texels, resampled onto the grid ``shape`` of the
    same layout (module docstring); differentiable, detached from nothing.

    Args:
        map_obj: the map whose conventions apply (CubeMap, LatLongMap, CylinderMap,
            SphereMap, HeightMap or NormalMap; its own data is not used).
        data (mi.TensorXf | numpy.ndarray): the values (any finite floats: θ may be negative).
        shape (tuple): the target shape; only the spatial sides may differ from data's.

    Raises:
        TypeError: a map of another kind. ValueError: a shape of another layout.
    """
    if not isinstance(data, mi.TensorXf):
        data = mi.TensorXf(np.ascontiguousarray(data, dtype=np.float32))
    shape = tuple(int(s) for s in shape)
    source = tuple(data.shape)
    if len(shape) != len(source) or _layout(map_obj, shape) != _layout(map_obj, source):
        raise ValueError(f"resample(): target shape {list(shape)} has another layout than "
                         f"the data's {list(source)}")
    if shape == source:
        return mi.TensorXf(data)
    if isinstance(map_obj, CubeMap):
        return _cube_resample(data, shape)
    if type(map_obj) not in _AXES:
        raise TypeError(f"resample(): no texel convention for {type(map_obj).__name__}")
    return _texture_resample(map_obj, data, shape)


@dataclass(frozen=True)
class LevelPlan:
    """The levels of a fit: per level, its iteration range and every parameter's shape.

    ``ends[k]`` is the iteration count at the end of level k; ``shapes[k][i]`` the data shape
    of parameter i there (the last level's are the maps' own).
    """

    ends: tuple
    shapes: tuple

    @property
    def count(self) -> int:
        return len(self.ends)

    def level_of(self, iteration: int) -> int:
        """The level iteration ``iteration`` (0-based) belongs to."""
        return next(k for k, end in enumerate(self.ends) if iteration < end) \
            if iteration < self.ends[-1] else self.count - 1

    def bounds(self, level: int) -> tuple[int, int]:
        """(first iteration, end) of ``level``."""
        return (self.ends[level - 1] if level else 0), self.ends[level]

    @classmethod
    def checked(cls, owner: str, levels, iterations: int, maps: list, shapes: list
                ) -> "LevelPlan":
        """The plan of ``levels`` ("auto", a count, or the iteration fractions per level,
        coarsest first) for ``iterations`` over maps of ``shapes`` (see :func:`diffenv.fit.fit`).

        Raises:
            ValueError: a bad count or fractions, or a level that would shrink a map below
                its minimum side.
        """
        fractions = _fractions(owner, levels, iterations, maps, shapes)
        count = len(fractions)
        for map_obj, shape in zip(maps, shapes):
            smallest = min(_spatial(map_obj, shape)) / 2 ** (count - 1)
            if round(smallest) < _minimum_side(map_obj):
                raise ValueError(f"{owner}: levels={levels!r} halves the map of shape "
                                 f"{list(shape)} {count - 1} times, below its minimum side "
                                 f"{_minimum_side(map_obj)}; use fewer levels")
        cumulative = np.cumsum(fractions) / np.sum(fractions)
        ends = [int(round(c * iterations)) for c in cumulative]
        ends[-1] = iterations
        if any(b <= a for a, b in zip([0] + ends[:-1], ends)):
            raise ValueError(f"{owner}: levels={levels!r} leaves a level without iterations "
                             f"for iterations={iterations}")
        return cls(tuple(ends), tuple(
            tuple(level_shape(m, s, count - 1 - k) for m, s in zip(maps, shapes))
            for k in range(count)))

    def describe(self) -> dict:
        """JSON-serialisable form (part of the checkpoint fingerprint)."""
        return {"ends": list(self.ends), "shapes": [[list(s) for s in level]
                                                    for level in self.shapes]}


#: Iteration share of each level under "auto" (and for an integer count), coarsest first:
#: the finest level, with the most unknowns and the noisiest per-texel gradients, gets half.
def _default_fractions(count: int) -> list[float]:
    return [1.0] * count if count == 1 else \
        [0.5 / (count - 1)] * (count - 1) + [0.5]


def _auto_count(iterations: int, maps: list, shapes: list) -> int:
    count = 1
    while count < AUTO_MAX_LEVELS:
        if any(min(_spatial(m, s)) / 2 ** count < AUTO_COARSEST for m, s in zip(maps, shapes)):
            break
        if min(f * iterations for f in _default_fractions(count + 1)) < MIN_LEVEL_ITERATIONS:
            break
        count += 1
    return count


def _fractions(owner: str, levels, iterations: int, maps: list, shapes: list) -> list[float]:
    if isinstance(levels, str):
        _checks.choice(owner, "levels", levels, ("auto",))
        return _default_fractions(_auto_count(iterations, maps, shapes))
    if _checks.is_integer(levels):
        return _default_fractions(_checks.count(owner, "levels", levels))
    try:
        fractions = [float(f) for f in levels]
    except (TypeError, ValueError):
        raise TypeError(f"{owner}: levels must be 'auto', a level count or a sequence of "
                        f"iteration fractions, got {levels!r}") from None
    if not fractions or not all(math.isfinite(f) and f > 0 for f in fractions):
        raise ValueError(f"{owner}: levels as iteration fractions must be a non-empty "
                         f"sequence of finite numbers > 0, got {levels!r}")
    return fractions
