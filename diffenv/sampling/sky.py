"""The sky technique: the environment without its sun, on a coarse world-frame cube grid.

A rough conductor's GGX lobe has long tails, and under a sun they cross the sky's horizon into
its bright half, which BSDF sampling reaches rarely and with large weights. This technique
samples the sky's large-scale structure instead; multiple importance sampling
(:mod:`.estimator`) combines it with the BSDF and the bright set, so any density that agrees
with its own samples leaves the estimate unbiased, and a coarse one is enough.

The distribution (Pharr, Jakob & Humphreys, "Physically Based Rendering", 4th ed., §12.5:
piecewise-constant importance sampling of an environment, here on a cube's texels):

* cells: the texels of a cube of ``resolution``² faces in the *world* frame, whatever the map
  and its rotation (the map's own lookup reads the radiance);
* cell i has pmf_i ∝ L(c_i)·Ω_i: L the luminance of the lookup at the cell's centre c_i, Ω_i
  its exact solid angle; a cell whose L(c_i) exceeds ``sun_threshold`` × the map's mean
  radiance gets 0 (the bright set, :class:`~.bright.BrightSampler`, samples the sun);
* within a cell, uniform in the face coordinates (s, t): pdf_ω(d) = pmf_i · N²(1 + sc² +
  tc²)^{3/2} / 4, the Jacobian of the face's parametrisation (sc = 2s − 1, tc = 2t − 1);
* sampling: u₂ picks a row of cells (face and texel row) by inverting the rows' cumulative
  pmf, u₁ a cell of that row, both by binary searches of fixed length
  (:func:`~.guided.lower_bound`: the kernel does not depend on the map's values, so a fit's
  next map reuses it); their remainders in the chosen intervals are t and s within the
  cell, so stratified points stay stratified (a continuous map within every row, as the
  bright set's).

It is :class:`~.environment.EnvironmentSampler`'s distribution with ``sun_fraction`` 0 on
that grid, written for its one job: float32 tables of 6N² entries, one gather per pdf and
two short searches per sample (7 and 4 halvings on 16² faces). The general sampler's two
blocks of float64 cumulative sums and binary searches took 256 operations per sample and 148
per pdf in a render kernel, against 198 and 102 here, and this technique's pdf is evaluated
at every BSDF and bright-set sample of a rough conductor.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from .. import _checks
from ..maps.base import EnvironmentMap
from .environment import SUN_THRESHOLD, grid_cells, luminance, sun_cells
from .guided import lower_bound

__all__ = ["SKY_RESOLUTION", "SkySampler"]

#: Face resolution of the sky technique's cells: ~5.6° cells, what a sky's large-scale
#: variation (its horizon, the gradient to the zenith) needs.
SKY_RESOLUTION = 16
#: Largest float32 below 1: clamps the reused sample remainders into [0, 1).
_BELOW_ONE = 1.0 - 2.0 ** -24


class SkySampler:
    """World directions drawn from the sky of an environment (module docstring).

    .. code-block:: python

        sky = SkySampler(env)                # or sky_sampler(env): cached
        if sky.power > 0:                    # a map that is all sun has no sky to sample
            d, pdf = sky.sample(u1, u2)      # world directions, detached pdf
            sky.pdf(other_directions)        # the same density anywhere (0 in the sun)

    Args:
        env (EnvironmentMap): the environment (its current ``data``, read now).
        resolution (int): N ≥ 1, the grid's face resolution.
        sun_threshold (float): a cell is the sun's when its centre's luminance exceeds this
            multiple (> 0) of the map's mean radiance.

    Attributes:
        cells: the grid (``rows`` = 6N, ``cols`` = N; ``direction``, ``locate``).
        power (float): Σ L(c_i)·Ω_i over the cells with density (0: no technique).
    """

    #: Never modified after it is built: a frozen render describes it once
    #: (diffenv.render.frozen).
    _diffenv_stable = True

    def __init__(self, env: EnvironmentMap, resolution: int = SKY_RESOLUTION,
                 sun_threshold: float = SUN_THRESHOLD):
        owner = "SkySampler()"
        if not isinstance(env, EnvironmentMap):
            raise TypeError(f"{owner}: env must be an EnvironmentMap, got {type(env).__name__}")
        self.resolution = _checks.count(owner, "resolution", resolution)
        self.sun_threshold = _checks.positive(owner, "sun_threshold", sun_threshold)
        self.cells = grid_cells(env, 1, self.resolution, native=False)
        from .cache import environment_radiance
        with dr.suspend_grad():
            # the renderer's lookup: the same kernel as the bright set's cell lookups
            value = luminance(environment_radiance(env)(self.cells.centres()))
            dr.eval(value)
        # The table on the host: 6N² values, where each Dr.Jit reduction and scan would be a
        # kernel of its own to compile on a first render.
        brightness = np.asarray(value, dtype=np.float32)
        weight = self.cells.host_weights(brightness)
        weight[sun_cells(brightness, weight, self.sun_threshold)] = 0.0
        total = weight.sum()
        self.power = float(total)
        scale = 1.0 / total if total > 0 else 0.0
        self._pmf = mi.Float((weight * scale).astype(np.float32))
        cdf = np.cumsum(weight) * scale if total > 0 else np.ones_like(weight)
        self._cdf = mi.Float(cdf.astype(np.float32))
        # the rows' share (a row of cells is contiguous in the cumulative table)
        upper = cdf[self.cells.cols - 1::self.cells.cols]
        lower = np.concatenate([[0.0], upper[:-1]])
        self._row_cdf = mi.Float(upper.astype(np.float32))
        self._row_lower = mi.Float(lower.astype(np.float32))
        self._row_mass = mi.Float((upper - lower).astype(np.float32))
        # the largest float32 below the row's end: a target rounded up to the end would find
        # no cell of the row above it (the search would stop at the row's last cell, which
        # may be the sun's, of density 0)
        self._row_top = mi.Float(np.nextafter(upper.astype(np.float32), np.float32(0)))

    def sample(self, u1: mi.Float, u2: mi.Float, active: mi.Bool | bool = True
               ) -> tuple[mi.Vector3f, mi.Float]:
        """World directions drawn from the sky and their solid-angle pdf (detached; 0 on
        inactive lanes and for a map without sky)."""
        u1, u2 = dr.detach(mi.Float(u1)), dr.detach(mi.Float(u2))
        # A row by u2 (its remainder is t within the cell), then a cell of that row by u1
        # (its remainder s): a continuous map within every row, as the bright set's.
        # Binary searches of fixed length (the table sizes' logarithms): a guide table's
        # length depends on the data, and a fit's next map would compile a new kernel.
        rows, cols = self.cells.rows, self.cells.cols
        row = lower_bound(self._row_cdf, mi.UInt32(rows - 1), mi.UInt32(0),
                          mi.UInt32(rows - 1), (rows - 1).bit_length(), u2)
        lower = dr.gather(mi.Float, self._row_lower, row)
        mass = dr.gather(mi.Float, self._row_mass, row)
        fv = (u2 - lower) / dr.select(mass > 0, mass, 1)
        target = dr.minimum(lower + dr.minimum(u1, _BELOW_ONE) * mass,
                            dr.gather(mi.Float, self._row_top, row))
        start = row * cols
        index = lower_bound(self._cdf, mi.UInt32(rows * cols - 1), start, start + (cols - 1),
                            (cols - 1).bit_length(), target)
        upper = dr.gather(mi.Float, self._cdf, index)
        pmf = dr.gather(mi.Float, self._pmf, index)
        drawn = mi.Bool(active) & (pmf > 0)
        fu = (target - (upper - pmf)) / dr.select(drawn, pmf, 1)
        row = index // cols                    # the cell's own (rounding may cross rows)
        d, density = self.cells.direction(row, index - row * cols,
                                          dr.clip(fu, 0, _BELOW_ONE),
                                          dr.clip(fv, 0, _BELOW_ONE))
        return d, dr.select(drawn, pmf * density, 0)

    def pdf(self, d: mi.Vector3f, active: mi.Bool | bool = True) -> mi.Float:
        """Solid-angle pdf of :meth:`sample` at unit world directions ``d`` (detached)."""
        active = mi.Bool(active)
        # any direction, a NaN one on an inactive lane included, lies in a cell of the grid
        # (the GL face table sends zero and non-finite directions to a face's centre)
        cell, density, _, _ = self.cells.locate(dr.detach(mi.Vector3f(d)))
        return dr.select(active, dr.gather(mi.Float, self._pmf, cell, active) * density, 0)
