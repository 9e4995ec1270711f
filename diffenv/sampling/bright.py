"""The bright part of an environment map ("the sun"): its own distribution, sampled and evaluated.

The cells of :mod:`.environment`'s grids (each texel's footprint cut into k × k cells,
weighted by luminance × solid angle) whose luminance exceeds ``threshold`` × the map's mean
radiance are the *bright set*; everything else is left to BSDF sampling, which the
estimator combines with this technique by multiple importance sampling (Veach 1997, ch. 9),
so no direction is left without density and nothing is biased. A sun covers a few texels,
so the distribution is a short table:

* the bright cells in storage order, their cumulative pmf (float32, normalised in float64)
  padded with ones to a power of two, searched by a fixed number of halvings (the size
  enters the kernel only through that power, so a map whose sun changes size between two
  renders rarely compiles a new kernel);
* within the cell, a density ∝ the bilinear interpolant of the map's luminance at the cell's
  four corners (``mi.warp.square_to_bilinear``, in the cell's fractions (fu, fv)): with
  bilinear filtering and even k a cell lies in one bilinear patch of the lookup, so the
  sampled density follows the radiance across a sun's soft rim, where a density uniform in
  the cell would make L/p vary by the rim's whole contrast. (On a lat-long map fv is linear
  in cos θ, the lookup in θ: equal up to the cell's curvature.) Each corner is kept at
  least :data:`CORNER_FLOOR` × the corners' mean, so a lookup that is not bilinear in the
  cell (a cube face's edge, a map resampled onto the world-frame grid) never meets a
  vanishing density where it is bright; ``"nearest"`` maps are sampled uniformly in the cell;
* the remainders of the two uniform numbers inside their pmf intervals are the square's two
  coordinates (continuous maps, so stratified points stay stratified);
* for :meth:`pdf`, the slot of every cell of the grid in the bright set (0: none), read only
  where a direction lies inside a cap around the bright set (a bound computed when
  building: a sun fills a small cap, so most lanes skip the read).

Densities, decisions and pdfs are detached; radiance comes from ``env.lookup`` (which carries
the gradients). The tables are built on the host from the cells' luminance, read back once:
each Dr.Jit reduction or scatter would be one more kernel to compile on a first render.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from .. import _checks
from ..maps.base import EnvironmentMap
from ..maps.cube import CubeMap
from ..maps.latlong import LatLongMap
from .guided import GuidedCdf
from .environment import (CUBE_RESOLUTION, apply_rotation, grid_cells, luminance,
                          map_rotation)

#: A cell is bright when its luminance exceeds this multiple of the mean radiance of the
#: cells that are not (module docstring).
BRIGHT_THRESHOLD = 16.0
#: Fixed-point steps of that level, from the whole map's mean.
LEVEL_ITERATIONS = 4
#: Subdivision of the default grid: at most this many cells per texel and axis, and at most
#: this many cells in all (a 6×64² cube gets k = 8, a 256×512 lat-long map k = 4).
MAX_SUBDIVISION = 8
MAX_CELLS = 1 << 21
#: Smallest corner value of a cell's bilinear density, as a fraction of its corners' mean
#: (bounds L/p at 1/CORNER_FLOOR of the cell's own ratio wherever the lookup is not bilinear).
CORNER_FLOOR = 1.0 / 64
#: Largest float32 below 1.
_BELOW_ONE = 1.0 - 2.0 ** -24


def _default_subdivision(env: EnvironmentMap, cube_resolution: int) -> int:
    """The largest k ≤ MAX_SUBDIVISION with at most MAX_CELLS cells (at least 1)."""
    if isinstance(env, (CubeMap, LatLongMap)):
        texels = int(np.prod(env.shape[:-1]))
    else:
        texels = 6 * cube_resolution ** 2
    k = MAX_SUBDIVISION
    while k > 1 and texels * k * k > MAX_CELLS:
        k //= 2
    return k


class BrightSampler:
    """Directions drawn from the bright cells of an environment ∝ luminance × solid angle.

    .. code-block:: python

        bright = BrightSampler(env)          # or bright_sampler(env): cached
        if bright.count:                     # a map without a bright set has no technique
            d, pdf = bright.sample(u1, u2)   # world directions, detached pdf
            bright.pdf(other_directions)     # the same density anywhere (0 off the set)

    Args:
        env (EnvironmentMap): the environment (its current ``data``, read now).
        threshold (float): a cell is bright above this multiple (> 0) of the mean radiance.
        subdivision (int | None): k ≥ 1 cells per texel along each axis
            (:mod:`.environment`); None: the largest k ≤ :data:`MAX_SUBDIVISION` whose grid
            has at most :data:`MAX_CELLS` cells (finer cells follow the bilinear texels more
            closely: less noise for the same samples).
        cube_resolution (int): face resolution of the grid of a map that is neither a cube
            nor a lat-long map.

    Attributes:
        count (int): the number of bright cells (0: no bright set).
        power (float): their share of the map's luminance × solid angle, in [0, 1].
        cutoff (float | None): the luminance above which a cell is bright (None without a
            bright set).
        world_axis (np.ndarray | None): the unit world-frame axis (float64, ``[3]``) of a cone
            that holds every bright cell whole, the cells' power-weighted mean direction (None
            without a bright set).
        cap_angle (float): that cone's half-angle in radians (π without a bright set).
    """

    #: Never modified after it is built: a frozen render describes it once
    #: (diffenv.render.frozen).
    _diffenv_stable = True

    def __init__(self, env: EnvironmentMap, threshold: float = BRIGHT_THRESHOLD,
                 subdivision: int | None = None, cube_resolution: int = CUBE_RESOLUTION):
        owner = "BrightSampler()"
        if not isinstance(env, EnvironmentMap):
            raise TypeError(f"{owner}: env must be an EnvironmentMap, got {type(env).__name__}")
        self.threshold = _checks.positive(owner, "threshold", threshold)
        k = _default_subdivision(env, cube_resolution) if subdivision is None else \
            _checks.count(owner, "subdivision", subdivision)
        cube_resolution = _checks.count(owner, "cube_resolution", cube_resolution)
        self.cells = grid_cells(env, k, cube_resolution)
        self._to_world = map_rotation(env)
        self._to_local = None if self._to_world is None else self._to_world.T
        self._build(env, self._luminance_at(env, self.cells.centres()))

    def _build(self, env: EnvironmentMap, luminance: mi.Float) -> None:
        # On the host from here: only the cells' luminance is read back (one array), the
        # level, the set and its tables are a few numpy passes, and the tables go back to
        # the device as data. Done with Dr.Jit, each reduction, compression, cumulative sum
        # and scatter below was a kernel of its own, compiled on the first render: about
        # fifteen kernels, most of a first call's time (start-up is mostly compilation).
        luminance = np.asarray(luminance, dtype=np.float32)
        omega = self.cells.host_solid_angles()
        weight = self.cells.host_weights(luminance)
        total = weight.sum()
        # The level the bright set is measured against is the mean radiance of the *rest*:
        # a sun dominates the whole map's mean, and BSDF-sampled texels far above the sky's
        # level are what makes fireflies. A few fixed-point steps from the overall mean.
        threshold = np.float32(self.threshold)
        level = np.float32(total / (4 * math.pi))
        total_omega = omega.astype(np.float64).sum()
        with np.errstate(invalid="ignore", divide="ignore"):     # no rest: NaN, no set
            for _ in range(LEVEL_ITERATIONS):
                # the rest's sums as the whole's minus the few cells above the level
                above = np.flatnonzero(luminance > threshold * level)
                level = np.float32((total - weight[above].sum())
                                   / (total_omega - omega[above].astype(np.float64).sum()))
        chosen = np.flatnonzero((luminance > threshold * level) & (weight > 0))
        self.count = int(chosen.size)
        self.power = 0.0
        self.cutoff = None
        self.world_axis, self.cap_angle = None, math.pi
        if self.count == 0:
            return
        self.cutoff = float(threshold * level)
        chosen_weight = weight[chosen]
        bright_total = chosen_weight.sum()
        self.power = float(bright_total / total)
        cdf = np.cumsum(chosen_weight) / bright_total
        self._pmf = mi.Float((chosen_weight / bright_total).astype(np.float32))
        row = chosen // self.cells.cols
        self._row = mi.UInt32(row.astype(np.uint32))
        self._col = mi.UInt32((chosen - row * self.cells.cols).astype(np.uint32))
        self._cdf = GuidedCdf(cdf.astype(np.float32))
        self._rows(row, cdf)
        slot = np.zeros(self.cells.rows * self.cells.cols, dtype=np.uint32)
        slot[chosen] = np.arange(1, self.count + 1, dtype=np.uint32)
        self._slot = mi.UInt32(slot)
        centres, self._corners = self._corner_densities(env)
        self._cap(centres, chosen_weight)

    def _corner_densities(self, env: EnvironmentMap) -> tuple[np.ndarray, mi.Float]:
        """The bright cells' centre directions (map frame, ``[count, 3]``) and their bilinear
        densities on the unit square: corner values (v00, v10, v01, v11) of mean 1,
        interleaved (cell i at 4i … 4i + 3: one packet gather reads them; module docstring;
        all 1 for a ``"nearest"`` map)."""
        # One set of directions for every cell's four corners and its centre (lane 5i + k:
        # corner (k & 1, k >> 1) of bright cell i for k < 4, the centre for k = 4), read by
        # one lookup that is the cell centres' kernel (the directions are evaluated first):
        # its code is compiled once, and start-up is mostly compilation.
        lane = dr.arange(mi.UInt32, 5 * self.count)
        cell = lane // 5
        corner = lane - cell * 5
        centre = corner == 4
        d, _ = self.cells.direction(dr.gather(mi.UInt32, self._row, cell),
                                    dr.gather(mi.UInt32, self._col, cell),
                                    dr.select(centre, 0.5, mi.Float(corner & 1)),
                                    dr.select(centre, 0.5, mi.Float(corner >> 1)))
        dr.eval(d)
        # per component: reading a Vector3f whole would interleave it in a kernel of its own
        points = np.stack([np.asarray(c, dtype=np.float64) for c in (d.x, d.y, d.z)],
                          axis=-1).reshape(self.count, 5, 3)
        if env.filter != "linear":
            return points[:, 4], dr.full(mi.Float, 1.0, 4 * self.count)
        values = self._luminance_at(env, d).reshape(self.count, 5)[:, :4].astype(np.float64)
        mean = values.mean(axis=1, keepdims=True)
        values = np.maximum(values, CORNER_FLOOR * mean)
        mean = values.mean(axis=1, keepdims=True)
        # a bright cell whose corners are all black (a lookup far from bilinear): uniform
        normalised = np.where(mean > 0, values / np.where(mean > 0, mean, 1), 1)
        return points[:, 4], mi.Float(normalised.astype(np.float32).ravel())

    def _luminance_at(self, env: EnvironmentMap, d: mi.Vector3f) -> np.ndarray:
        """The luminance of the map's lookup along (evaluated) map-frame directions ``d``,
        on the host: by the renderer's own lookup (:class:`~.texels.Radiance`, the same
        values; for a cube map a third of the generic lookup's code, and the same kernel as
        the renders' cell tables), compiled once for the centres and the corners."""
        from .cache import environment_radiance
        with dr.suspend_grad():
            value = luminance(environment_radiance(env)(self._world(d)))
            dr.eval(value)
        return np.asarray(value, dtype=np.float32)

    def _corners_of(self, index: mi.UInt32, active: mi.Bool | bool = True) -> mi.Vector4f:
        return dr.gather(mi.Vector4f, self._corners, index, active)

    def _rows(self, row: np.ndarray, cdf: np.ndarray) -> None:
        """The grid rows that hold bright cells, and the pmf range of each (two-level
        sampling: a row by one uniform number, a cell of that row by the other)."""
        last = np.flatnonzero(np.append(row[1:] != row[:-1], True))     # each row's last cell
        upper = cdf[last]
        lower = np.concatenate([[0.0], upper[:-1]])
        self.row_count = len(last)
        self._row_cdf = GuidedCdf(upper.astype(np.float32))
        self._row_lower = mi.Float(lower.astype(np.float32))
        self._row_mass = mi.Float((upper - lower).astype(np.float32))

    def _cap(self, points: np.ndarray, weight: np.ndarray) -> None:
        """A cone around the bright set (map frame) that holds every bright cell whole
        (``points``: the cells' centre directions, ``[count, 3]``)."""
        axis = (weight[:, None] * points).sum(axis=0)
        norm = np.linalg.norm(axis)
        angle = math.pi
        if norm > 0:
            axis = axis / norm
            spread = float(np.arccos(np.clip(points @ axis, -1, 1)).max())
            angle = spread + self.cells.max_radius()
            # on the host and in the world frame too: render.edges finds the pixels whose
            # footprint the bright set lights only in part
            self.world_axis = axis if self._to_world is None else self._to_world @ axis
            self.cap_angle = angle
        # opaque, not literals: a fit rebuilds the sampler every iteration with a slightly
        # different cap, and a literal would recompile every render kernel that reads it
        self._axis = dr.opaque(mi.Vector3f, [float(a) for a in
                                             (axis if norm > 0 else (0.0, 0.0, 1.0))])
        # Beyond a hemisphere the cap would reject too little to be worth its test.
        self._cos_cap = None if angle >= 0.5 * math.pi else dr.opaque(mi.Float,
                                                                          math.cos(angle))

    # ---- sampling -----------------------------------------------------------------------

    def sample(self, u1: mi.Float, u2: mi.Float, active: mi.Bool | bool = True
               ) -> tuple[mi.Vector3f, mi.Float]:
        """World directions drawn from the bright set and their solid-angle pdf (detached).

        Requires ``count > 0``. ``u1`` picks the cell (its remainder is the cell's first
        coordinate), ``u2`` the second coordinate.
        """
        u1, u2 = dr.detach(mi.Float(u1)), dr.detach(mi.Float(u2))
        # A row by u2 (its remainder is the cell's second coordinate), then a cell of that
        # row by u1 (its remainder the first): a continuous map within every row.
        row = self._row_cdf.search(u2)
        lower = dr.gather(mi.Float, self._row_lower, row)
        mass = dr.gather(mi.Float, self._row_mass, row)
        fv = dr.clip((u2 - lower) / mass, 0, 1)
        target = lower + dr.minimum(u1, _BELOW_ONE) * mass
        index = self._cdf.search(target)
        upper = dr.gather(mi.Float, self._cdf.cdf, index)
        pmf = dr.gather(mi.Float, self._pmf, index)
        fu = dr.clip((target - (upper - pmf)) / pmf, 0, 1)
        c = self._corners_of(index)
        point, within = mi.warp.square_to_bilinear(c.x, c.y, c.z, c.w, mi.Point2f(fu, fv))
        d, density = self.cells.direction(dr.gather(mi.UInt32, self._row, index),
                                          dr.gather(mi.UInt32, self._col, index),
                                          dr.clip(point.x, 0, 1), dr.clip(point.y, 0, 1))
        return self._world(d), dr.select(mi.Bool(active), pmf * within * density, 0)

    def pdf(self, d: mi.Vector3f, active: mi.Bool | bool = True) -> mi.Float:
        """The solid-angle pdf of :meth:`sample` at unit world directions ``d`` (detached)."""
        d = dr.detach(mi.Vector3f(d))
        if self._to_local is not None:
            d = apply_rotation(self._to_local, d)
        active = mi.Bool(active)
        if self._cos_cap is not None:
            active &= dr.dot(d, self._axis) >= self._cos_cap
        cell, density, fu, fv = self.cells.locate(d)
        slot = dr.gather(mi.UInt32, self._slot, cell, active)
        active &= slot > 0
        index = slot - 1
        c = self._corners_of(index, active)
        within = mi.warp.square_to_bilinear_pdf(c.x, c.y, c.z, c.w, mi.Point2f(fu, fv))
        return dr.select(active, dr.gather(mi.Float, self._pmf, index, active) * within
                         * density, 0)

    def _world(self, d: mi.Vector3f) -> mi.Vector3f:
        return d if self._to_world is None else apply_rotation(self._to_world, d)


__all__ = ["BRIGHT_THRESHOLD", "MAX_SUBDIVISION", "MAX_CELLS", "CORNER_FLOOR", "BrightSampler"]
