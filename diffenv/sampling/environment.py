"""Importance sampling of an environment map ∝ luminance × solid angle, with exact pdfs.

A piecewise-constant distribution over a grid of cells, inverted row by row and then within
the row, reusing each sample's remainder (Pharr, Jakob & Humphreys, "Physically Based
Rendering", "Infinite Area Lights"). Each texel's footprint is cut into k × k cells
(``subdivision``), weighted by the Rec. 709 luminance of the map's own filtered lookup at the
cell's centre times the cell's solid angle: with bilinear filtering and even k a cell lies in
one bilinear patch, where the centre value is the cell's mean, so the rim a lookup spreads
around a bright texel gets its share. Cells of zero weight have no density; the estimator's
BSDF sampling covers them, so nothing is biased.

* :class:`~diffenv.maps.cube.CubeMap` ``[6, N, N, C]``: the texels of a kN cube, (s, t)
  uniform in a cell: density pmf · (kN)²(1 + sc² + tc²)^{3/2}/4 (the gnomonic Jacobian).
* :class:`~diffenv.maps.latlong.LatLongMap` ``[H, W, C]``: texel (j, i) covers
  u ∈ [i/W, (i+1)/W], v ∈ [(j − ½)/(H − 1), (j + ½)/(H − 1)] ∩ [0, 1] (the lookup's
  align-corners rows), cut in k parts in u and in v; (u, cos θ) uniform in a cell: density
  pmf/Ω_cell (bounded at the poles).
* any other map: the cells of a cube of ``cube_resolution`` faces, in the world frame.

**Sun split.** Cells brighter than ``sun_threshold`` × the mean radiance are the *sun*, the
rest the *sky*; one float64 cumulative sum holds both distributions (so the sky keeps its
resolution under a sun 10⁵ times brighter). A sample picks the sun with probability
``sun_fraction`` (default ``None``: the sun's power share, i.e. plain luminance sampling);
the pdf is the mixture.

Sampling decisions and pdfs are detached; :meth:`EnvironmentSampler.sample` returns world
directions for ``env.lookup`` (which carries the gradients). Building reads nothing back to
the host.
"""

from __future__ import annotations

import functools
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from .. import _checks
from ..maps.base import EnvironmentMap
from ..maps.cube import CubeMap, cube_direction, cube_face_uv
from ..maps.latlong import LatLongMap, azimuth_direction, azimuth_u

try:        # maps/frames.py after the restructure, maps/base.py before it
    from ..maps.frames import apply_rotation
except ImportError:     # pragma: no cover - depends on the checkout's layout
    from ..maps.base import apply_rotation
try:
    from ..maps.convolution import cube_texel_solid_angles
except ImportError:     # pragma: no cover
    from ..maps.prefilter import cube_texel_solid_angles

#: Rec. 709 / sRGB luminance weights of linear RGB.
LUMINANCE = (0.2126, 0.7152, 0.0722)
#: A cell belongs to the sun when its luminance exceeds this multiple of the mean radiance.
SUN_THRESHOLD = 64.0
#: Default probability of drawing from the sun's distribution (None: the sun's power share).
SUN_FRACTION = None
#: Cells per texel along each axis: each texel's footprint is cut into k × k cells.
SUBDIVISION = 4
#: Face resolution of the cube grid (before subdivision) of a map that is neither a cube nor
#: a lat-long map.
CUBE_RESOLUTION = 64
#: Cell grids kept (:func:`grid_cells`; least recently used dropped first): the sky's and a
#: few map sizes (a coarse-to-fine fit's levels, an α sweep).
GRIDS_KEPT = 4
#: Samplers kept by :func:`environment_sampler` (least recently used dropped first).
CACHE_SIZE = 4
#: Largest float32 below 1: clamps the reused sample remainders into [0, 1).
_BELOW_ONE = 1.0 - 2.0 ** -24


# ------------------------------------------------------------------------------------------
#  The grids: directions and densities of the cells of a cube and of a lat-long map
# ------------------------------------------------------------------------------------------

class _Cells:
    """A grid of ``rows × cols`` cells over the sphere (row-major), in the map's frame.

    Subclasses set ``rows``, ``cols`` and ``solid_angles`` and implement ``direction(row,
    col, fu, fv) -> (d, density)`` (the point at fractions (fu, fv) of the cell, and
    pdf_ω / pmf there) and ``locate(d) -> (cell, density, fu, fv)`` (the cell holding unit
    direction ``d``, the density there, and the fractions of the cell at which it lies).
    """

    _centres = None                 # built on first use (:meth:`centres`)
    _host_solid_angles = None       # read back on first use (:meth:`host_solid_angles`)

    def centres(self) -> mi.Vector3f:
        """The direction of the centre of every cell, in storage order, evaluated: the
        grid's sizes are literals of this small kernel only, so the samplers' lookups at the
        centres (the map's filtered lookup, a large kernel) compile once for every grid of a
        map (the bright set's and the sky technique's)."""
        if self._centres is None:
            index = dr.arange(mi.UInt32, self.rows * self.cols)
            row = index // self.cols
            self._centres = self.direction(row, index - row * self.cols, mi.Float(0.5),
                                           mi.Float(0.5))[0]
            dr.eval(self._centres)
        return self._centres

    def host_solid_angles(self) -> np.ndarray:
        """``solid_angles`` as a float32 numpy array (read back once; the samplers build
        their tables on the host)."""
        if self._host_solid_angles is None:
            self._host_solid_angles = np.asarray(self.solid_angles, dtype=np.float32)
        return self._host_solid_angles

    def host_weights(self, luminance: np.ndarray) -> np.ndarray:
        """Luminance × solid angle of every cell (the samplers' weights), in float64 from
        the float32 product, on the host."""
        return (luminance * self.host_solid_angles()).astype(np.float64)

    def max_radius(self) -> float:
        """An upper bound (radians) on the angle between a cell's centre and its points."""
        raise NotImplementedError


class _CubeCells(_Cells):
    """Cells = the texels of a cube of ``resolution``² faces; row = face·N + texel row."""

    def __init__(self, resolution: int):
        self.n = resolution
        self.rows, self.cols = 6 * resolution, resolution
        self.solid_angles = cube_texel_solid_angles(resolution)
        dr.eval(self.solid_angles)      # as the centres: no grid literal in the lookups

    def max_radius(self) -> float:
        # A cell spans at most 2/N in tan-space at a face's centre: an angle below 2/N, and
        # its half-diagonal below √2/N.
        return 2.0 / self.n

    def _density(self, s: mi.Float, t: mi.Float) -> mi.Float:
        """pdf_ω / pmf at face coordinates (s, t): N²(1 + sc² + tc²)^{3/2}/4."""
        r2 = 1 + dr.square(2 * s - 1) + dr.square(2 * t - 1)
        return (self.n * self.n / 4.0) * r2 * dr.sqrt(r2)

    def direction(self, row: mi.UInt32, col: mi.UInt32, fu: mi.Float, fv: mi.Float):
        face = row // self.n
        s = (mi.Float(col) + fu) * (1.0 / self.n)
        t = (mi.Float(row - face * self.n) + fv) * (1.0 / self.n)
        return dr.normalize(cube_direction(face, s, t)), self._density(s, t)

    def locate(self, d: mi.Vector3f):
        face, s, t = cube_face_uv(d)
        x, y = s * self.n, t * self.n
        col, row = _cell_index(x, self.n), _cell_index(y, self.n)
        return ((face * self.n + row) * self.n + col, self._density(s, t),
                _fraction(x - mi.Float(col)), _fraction(y - mi.Float(row)))


class _LatLongCells(_Cells):
    """Cells = ``k × k`` parts of the footprints of the texels of an H × W lat-long map
    (module docstring): k·W columns in u, and k·H rows, each texel row's v-footprint cut into
    k equal parts; uniform in (u, cos θ) within a cell."""

    def __init__(self, height: int, width: int, k: int):
        self.height, self.k = height, k
        self.rows, self.cols = k * height, k * width
        j = np.arange(height, dtype=np.float64)[:, None]
        top = np.clip(j - 0.5, 0, height - 1)
        bottom = np.clip(j + 0.5, 0, height - 1)
        parts = np.arange(k + 1, dtype=np.float64)[None, :] / k
        edges = top + (bottom - top) * parts             # [H, k + 1] row coordinates y
        theta_top = np.pi / (height - 1) * edges[:, :-1].ravel()
        theta_bottom = np.pi / (height - 1) * edges[:, 1:].ravel()
        # cos a − cos b = 2 sin((b − a)/2) sin((a + b)/2): no cancellation near the poles.
        dz = 2 * np.sin(0.5 * (theta_bottom - theta_top)) * np.sin(0.5 * (theta_top + theta_bottom))
        self._z_top = mi.Float(np.cos(theta_top).astype(np.float32))
        self._dz = mi.Float(dz.astype(np.float32))
        self._inv_omega = mi.Float((self.cols / (2 * np.pi) / dz).astype(np.float32))
        row_omega = (2 * np.pi / self.cols * dz).astype(np.float32)
        self._host_solid_angles = np.repeat(row_omega, self.cols)
        self.solid_angles = mi.Float(self._host_solid_angles)

    def max_radius(self) -> float:
        # The full diagonal of the widest cell (at the equator): 2π/cols by π/((H − 1)k).
        return math.hypot(2 * math.pi / self.cols, math.pi / ((self.height - 1) * self.k))

    def direction(self, row: mi.UInt32, col: mi.UInt32, fu: mi.Float, fv: mi.Float):
        z = dr.gather(mi.Float, self._z_top, row) - fv * dr.gather(mi.Float, self._dz, row)
        z = dr.clip(z, -1, 1)
        u = (mi.Float(col) + fu) * (1.0 / self.cols)
        d = azimuth_direction(u, z, dr.sqrt(dr.maximum(1 - dr.square(z), 0)))
        return d, dr.gather(mi.Float, self._inv_omega, row)

    def locate(self, d: mi.Vector3f):
        x = azimuth_u(d) * self.cols
        col = _cell_index(x, self.cols)
        last = self.height - 1
        y = dr.safe_acos(d.y) * (dr.inv_pi * last)
        texel_row = _floor_in_range(y + 0.5, self.height)
        top = dr.maximum(texel_row - 0.5, 0)
        span = dr.minimum(texel_row + 0.5, last) - top
        part = _cell_index((y - top) / span * self.k, self.k)
        row = mi.UInt32(texel_row) * self.k + part
        # fv as direction() spends it: linear in cos θ across the cell's z range
        fv = (dr.gather(mi.Float, self._z_top, row) - d.y) / dr.gather(mi.Float, self._dz, row)
        return (row * self.cols + col, dr.gather(mi.Float, self._inv_omega, row),
                _fraction(x - mi.Float(col)), _fraction(fv))


def _floor_in_range(x: mi.Float, count: int) -> mi.Float:
    """⌊x⌋ clamped into [0, count − 1] as a float, a NaN (a degenerate direction) to 0.

    The NaN goes by a comparison (false for a NaN), not by ``dr.clip``: whether a minimum or
    maximum passes a NaN operand through depends on the operand order of the instruction
    LLVM picks, so a clip could leave it, and its conversion to an integer is undefined (in
    LLVM and in PTX): an index read out of bounds, in some kernels only."""
    return dr.minimum(dr.select(x > 0, dr.floor(x), 0), count - 1)


def _fraction(f: mi.Float) -> mi.Float:
    """A position within a cell clamped into [0, 1] (rounding puts it a little outside)."""
    return dr.clip(f, 0, 1)


def _cell_index(x: mi.Float, count: int) -> mi.UInt32:
    """:func:`_floor_in_range` as an index, converted only once it is in range."""
    return mi.UInt32(_floor_in_range(x, count))


def luminance(radiance: mi.Color3f) -> mi.Float:
    """The Rec. 709 luminance of linear RGB radiance, clamped at 0 (what the samplers'
    densities weigh)."""
    return dr.maximum(sum(w * channel for w, channel in zip(LUMINANCE, radiance)), 0)


def sun_cells(luminance: np.ndarray, weight: np.ndarray, threshold: float) -> np.ndarray:
    """The cells whose luminance exceeds ``threshold`` × the map's mean radiance (Σ weight
    over the sphere's 4π), as a boolean array: the sun's, which the whole-map sampler puts in
    a block of its own and the sky technique leaves to the bright set."""
    return luminance > np.float32(threshold * weight.sum() / (4 * math.pi))


def grid_cells(env: EnvironmentMap, k: int, cube_resolution: int,
               native: bool = True) -> _Cells:
    """The cell grid of ``env``: its own texels cut k × k for a cube or lat-long map (with
    ``native``), else the cells of a cube of ``cube_resolution``² faces (k × k each) in the
    world frame."""
    if native and isinstance(env, LatLongMap):
        return _grid(mi.variant(), "latlong", int(env.shape[0]), int(env.shape[1]), k)
    return _grid(mi.variant(), "cube", k * int(env.shape[1] if native and isinstance(env, CubeMap)
                                                 else cube_resolution))


@functools.lru_cache(maxsize=GRIDS_KEPT)
def _grid(variant: str, kind: str, *size: int) -> _Cells:
    """The grid of ``kind`` and ``size``, built once: it depends on the sizes alone, and a
    sampler is rebuilt for every new map (a fit's snapshots; ``variant`` keys the arrays).
    A grid holds its centres and solid angles, ~20 bytes per cell (at most MAX_CELLS = 2²¹
    cells for the bright set's: ~40 MB)."""
    return _LatLongCells(*size) if kind == "latlong" else _CubeCells(*size)


def map_rotation(env: EnvironmentMap, native: bool = True) -> np.ndarray | None:
    """The map-to-world rotation of a native (cube or lat-long) grid, None if identity or
    for the world-frame cube grid of any other map (or of any map, without ``native``)."""
    if native and isinstance(env, (CubeMap, LatLongMap)) and \
            not np.array_equal(env.to_world, np.eye(3)):
        return env.to_world
    return None


# ------------------------------------------------------------------------------------------
#  The sampler
# ------------------------------------------------------------------------------------------

class EnvironmentSampler:
    """Directions drawn ∝ the environment's luminance, and their solid-angle pdf.

    .. code-block:: python

        sampler = EnvironmentSampler(env)          # once per render call (or environment_sampler)
        d, pdf = sampler.sample(u1, u2)            # world directions, detached pdf
        radiance = env.lookup(d, pdf > 0)          # gradients reach env.data
        sampler.pdf(d_other)                       # the same density anywhere (for MIS)

    Args:
        env (EnvironmentMap): the environment (its current ``data``, read now).
        sun_fraction (float | None): probability in [0, 1] of sampling the sun's cells when
            the map has any (``None``: their share of the power, i.e. no split).
        sun_threshold (float): a cell is sun when brighter than this multiple (> 0) of the
            map's mean radiance.
        subdivision (int): k ≥ 1: each texel's footprint is cut into k × k cells, each
            weighted by the filtered lookup at its centre (module docstring).
        cube_resolution (int): face resolution of the cube grid of a map other than a cube
            or a lat-long map (of every map without ``native_grid``).
        native_grid (bool): a cube or lat-long map's own texels (True), or the world-frame
            cube grid of ``cube_resolution`` whatever the map (False: a coarse density;
            with ``sun_fraction`` 0 and one cell per texel it is the distribution of the sky
            technique, :class:`~diffenv.sampling.sky.SkySampler`).

    Raises:
        TypeError: ``env`` is not an EnvironmentMap. ValueError: a bad option.
    """

    #: Never modified after it is built: a frozen render describes it once
    #: (diffenv.render.frozen).
    _diffenv_stable = True

    def __init__(self, env: EnvironmentMap, sun_fraction: float | None = SUN_FRACTION,
                 sun_threshold: float = SUN_THRESHOLD, subdivision: int = SUBDIVISION,
                 cube_resolution: int = CUBE_RESOLUTION, native_grid: bool = True):
        owner = "EnvironmentSampler()"
        if not isinstance(env, EnvironmentMap):
            raise TypeError(f"{owner}: env must be an EnvironmentMap, got {type(env).__name__}")
        if sun_fraction is not None:
            sun_fraction = _checks.real(owner, "sun_fraction", sun_fraction, 0, 1)
        self.sun_fraction = sun_fraction
        self.sun_threshold = _checks.positive(owner, "sun_threshold", sun_threshold)
        k = _checks.count(owner, "subdivision", subdivision)
        cube_resolution = _checks.count(owner, "cube_resolution", cube_resolution)

        native_grid = bool(native_grid)
        self.cells = grid_cells(env, k, cube_resolution, native_grid)
        self._to_world = map_rotation(env, native_grid)
        self._to_local = None if self._to_world is None else self._to_world.T
        from .cache import environment_radiance
        with dr.suspend_grad():
            # the renderer's lookup (the bright set's kernel too, :class:`~.bright.BrightSampler`)
            radiance = environment_radiance(env)(self._world(self.cells.centres()))
        self._build(luminance(radiance))

    def _build(self, radiance: mi.Float) -> None:
        """The two cumulative sums (sun block, then sky block) from the cells' luminance,
        on the host (one array read back; as Dr.Jit reductions and scans each would be a
        kernel to compile on a first render)."""
        count = self.count = self.cells.rows * self.cells.cols
        dr.eval(radiance)
        radiance = np.asarray(radiance, dtype=np.float32)
        weight = self.cells.host_weights(radiance)
        sun = sun_cells(radiance, weight, self.sun_threshold)
        cdf = np.cumsum(np.concatenate([np.where(sun, weight, 0), np.where(sun, 0, weight)]))
        sun_total = float(cdf[count - 1])
        sky_total = float(cdf[2 * count - 1]) - sun_total
        total = sun_total + sky_total
        if self.sun_fraction is None:
            share = sun_total / total if total > 0 else 0.0
        else:
            share = self.sun_fraction if sky_total > 0 else 1.0
        self._cdf = mi.Float64(cdf)
        # opaque, not literals: the render kernels read them, and a literal would compile
        # them anew for every map
        self._sun_total = dr.opaque(mi.Float64, sun_total)
        self._sky_total = dr.opaque(mi.Float64, sky_total)
        #: Probability of drawing from the sun's block (0 without a sun).
        self.sun_probability = dr.opaque(mi.Float64, share if sun_total > 0 else 0.0)
        #: Σ luminance × solid angle over the cells (the map's luminous "power").
        self.power = dr.opaque(mi.Float, total)

    # ---- sampling -----------------------------------------------------------------------

    def _block_stats(self, sun: mi.Bool):
        probability = dr.select(sun, self.sun_probability, 1 - self.sun_probability)
        total = dr.select(sun, self._sun_total, self._sky_total)
        return probability, total

    def sample(self, u1: mi.Float, u2: mi.Float, active: mi.Bool | bool = True
               ) -> tuple[mi.Vector3f, mi.Float]:
        """World directions drawn from the distribution, and their solid-angle pdf.

        Args:
            u1, u2 (mi.Float): uniform samples in [0, 1) (e.g. one pair of
                :func:`~diffenv.sampling.qmc.sample_pair`).
            active (mi.Bool | bool): lanes to sample.

        Returns:
            ``(d, pdf)``: unit world directions and their pdf (detached); pdf = 0 on inactive
            lanes and for an all-black map.
        """
        cells = self.cells
        cols = cells.cols
        u1, u2 = mi.Float64(dr.detach(mi.Float(u1))), mi.Float64(dr.detach(mi.Float(u2)))
        c = self.sun_probability
        sun = u1 < c
        u1 = dr.select(sun, u1 / dr.select(c > 0, c, 1), (u1 - c) / dr.select(c < 1, 1 - c, 1))
        probability, total = self._block_stats(sun)
        target = dr.select(sun, 0, self._sun_total) + dr.minimum(u1, _BELOW_ONE) * total

        cdf = self._cdf
        last_row = 2 * cells.rows - 1
        row = dr.binary_search(0, last_row, lambda r: dr.gather(
            mi.Float64, cdf, mi.UInt32(r) * cols + (cols - 1)) <= target)
        row_start = row * cols
        # masked gathers (0 where masked): a select around an unmasked one would still read
        # index −1, which wraps to 2³² − 1, out of bounds (a crash in some kernels)
        before_row = dr.gather(mi.Float64, cdf, row_start - 1, row > 0)
        row_total = dr.gather(mi.Float64, cdf, row_start + (cols - 1)) - before_row
        fv = (target - before_row) / row_total

        target_col = before_row + mi.Float64(dr.minimum(u2, _BELOW_ONE)) * row_total
        col = dr.binary_search(0, cols - 1, lambda k: dr.gather(
            mi.Float64, cdf, row_start + k) <= target_col)
        index = row_start + col
        before = dr.gather(mi.Float64, cdf, index - 1, index > 0)
        weight = dr.gather(mi.Float64, cdf, index) - before
        fu = (target_col - before) / weight

        local_row = dr.select(row >= cells.rows, row - cells.rows, row)
        clamp = lambda f: dr.clip(mi.Float(f), 0, _BELOW_ONE)     # noqa: E731
        d, density = cells.direction(local_row, col, clamp(fu), clamp(fv))
        pdf = mi.Float(probability * weight / total) * density
        valid = mi.Bool(active) & (total > 0) & (weight > 0)
        return self._world(d), dr.select(valid, pdf, 0)

    def pdf(self, d: mi.Vector3f, active: mi.Bool | bool = True) -> mi.Float:
        """Solid-angle pdf of :meth:`sample` at unit world directions ``d`` (detached)."""
        d = dr.detach(mi.Vector3f(d))
        # inactive lanes may hold anything (a background lane's NaN normal gives NaN
        # directions): give them a harmless direction so every index below stays in range
        active = mi.Bool(active) & dr.all(dr.isfinite(d)) & (dr.squared_norm(d) > 0)
        d = dr.select(active, d, mi.Vector3f(0, 0, 1))
        if self._to_local is not None:
            d = apply_rotation(self._to_local, d)
        cell, density, _, _ = self.cells.locate(d)
        pmf = mi.Float64(0)
        for block, sun in ((0, True), (self.count, False)):
            index = cell + block
            before = dr.gather(mi.Float64, self._cdf, index - 1, index > 0)
            weight = dr.gather(mi.Float64, self._cdf, index) - before
            probability, total = self._block_stats(mi.Bool(sun))
            pmf += dr.select(total > 0, probability * weight / total, 0)
        return dr.select(active, mi.Float(pmf) * density, 0)

    def _world(self, d: mi.Vector3f) -> mi.Vector3f:
        return d if self._to_world is None else apply_rotation(self._to_world, d)


def environment_sampler(env: EnvironmentMap, sun_fraction: float | None = SUN_FRACTION,
                        sun_threshold: float = SUN_THRESHOLD, subdivision: int = SUBDIVISION,
                        cube_resolution: int = CUBE_RESOLUTION,
                        native_grid: bool = True) -> EnvironmentSampler:
    """An :class:`EnvironmentSampler` of ``env``, reused while ``env.data`` is unchanged
    (:func:`diffenv.sampling.cache.cached`)."""
    from .cache import cached
    return cached(EnvironmentSampler, env, sun_fraction, sun_threshold, subdivision,
                  cube_resolution, bool(native_grid))


__all__ = ["EnvironmentSampler", "environment_sampler", "grid_cells", "map_rotation", "luminance",
           "sun_cells",
           "LUMINANCE",
           "SUN_THRESHOLD", "SUN_FRACTION", "SUBDIVISION",
           "CUBE_RESOLUTION"]
