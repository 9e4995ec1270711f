"""A control variate for diffuse environment lighting: a horizon step plus order-2 harmonics.

A Lambertian surface reflects L_r = ρ ∫ f·vis·L·cos over the hemisphere H(n) of its shading
normal (f = 1/π; vis: the directions whose environment reaches the point, :mod:`.estimator`).
Take a model L̃ of the environment whose integral over every H(n) is known exactly:

    L̃(ω) = b·[ω_y > 0] + Σ_{l ≤ 2} c_lm Y_lm(ω),
    ∫_{H(n)} L̃(ω) (n·ω) dω = b·π(1 + n_y)/2 + Σ Â_l c_lm Y_lm(n),

the first the irradiance of a uniform upper hemisphere (a plane tilted by θ from the zenith
sees a share (1 + cos θ)/2 of it: the isotropic-sky view factor of solar engineering, Liu &
Jordan 1963), the second Ramamoorthi & Hanrahan 2001, eqs. 7–8 (the clamped cosine's
components above l = 2 are orthogonal to the model; :mod:`diffenv.maps.irradiance`). Then

    L̂ = (1/π)·∫ L̃ cos + MIS estimate of ∫ f·vis·(L − L̃)·cos
                       − BSDF estimate of ∫ f·(1 − vis)·L̃·cos

has the expectation ∫ f·vis·L·cos whatever L̃ is (a control variate with a known mean,
Owen 2013, "Monte Carlo theory, methods and examples", §8.9), and its variance is that of
L − L̃. The model is fitted to the map's radiance cut off at the bright set's level (a sun
would ring through every harmonic; its own technique samples it): b and the c_lm are the
least-squares fit, the L² projection onto the ten functions (the world horizon: y up,
docs/conventions.md). A sky's horizon is a near-step that neither harmonics nor stratified
samples resolve. The last term is the part of H(n) the environment
does not reach (bump-mapped surfaces, docs/conventions.md §7), estimated by the BSDF
samples that land there. A constant environment has L − L̃ = 0: an exact estimate.

The model is detached (a fit's texel gradient is that of the MC term, unbiased as before);
its integral carries the gradient of the normal.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

from ..maps.base import EnvironmentMap
from ..maps.irradiance import SH_COSINE_FACTORS, quadrature_grid
from ..maps.sh import C0, C1, SH_BANDS, SH_COUNT, sh_basis, sh_project

__all__ = ["ShControl"]


class ShControl:
    """The control variate of the module docstring for one environment.

    Args:
        env (EnvironmentMap): the environment (its current ``data``, read now, detached).
        cutoff (float | None): radiance above this (per channel) is cut to it before the fit
            (the bright set's level, :class:`~.bright.BrightSampler`); None: no cut.

    Attributes:
        step (mi.Color3f): b, the horizon step.
        coefficients (list[mi.Color3f]): the 9 harmonics' c_lm (in
            :func:`~diffenv.maps.sh.sh_basis` order).

    All are width-1 arrays: a kernel broadcasts them (a gather per coefficient and lane
    would cost more than the variance the model removes).
    """

    #: Never modified after it is built (diffenv.render.frozen).
    _diffenv_stable = True

    def __init__(self, env: EnvironmentMap, cutoff: float | None = None):
        if not isinstance(env, EnvironmentMap):
            raise TypeError(f"ShControl(): env must be an EnvironmentMap, got "
                            f"{type(env).__name__}")
        with dr.suspend_grad():
            directions, omega = quadrature_grid(env)
            radiance = env.lookup(directions)
            if cutoff is not None:
                radiance = dr.minimum(radiance, cutoff)
            weighted = radiance * omega
            # r_s = ∫ L·[y > 0] and r_k = ∫ L·Y_k (axis 1: the lanes; a Color3f's axis 0 is
            # its channels)
            upper = dr.sum(dr.select(directions.y > 0, weighted, 0), axis=1)
            packed = sh_project(directions, weighted)
            r = [dr.gather(mi.Color3f, packed, mi.UInt32(k)) for k in range(SH_COUNT)]
            # The least-squares model: the L² projection onto span{[y > 0], Y_00 … Y_22}. Its
            # Gram matrix is known: the Y_k are orthonormal, ∫[y > 0] = 2π, and the step meets
            # only Y_00 = C0 (∫ = 2π·C0) and Y_1,−1 = C1·y (∫ = π·C1); solved by the Schur
            # complement 2π − (2π·C0)² − (π·C1)² = π/4.
            g0, g1 = 2 * math.pi * C0, math.pi * C1
            self.step = mi.Color3f((upper - g0 * r[0] - g1 * r[1]) * (4 / math.pi))
            self.coefficients = [r[0] - g0 * self.step, r[1] - g1 * self.step] + r[2:]
        dr.eval(self.step, self.coefficients)

    def _harmonics(self, d: mi.Vector3f, band_factors=(1.0, 1.0, 1.0)) -> mi.Color3f:
        basis = sh_basis(d.x, d.y, d.z)
        total = mi.Color3f(0.0)
        for k, coefficient in enumerate(self.coefficients):
            total += coefficient * (band_factors[SH_BANDS[k]] * basis[k])
        return total

    def value(self, d: mi.Vector3f) -> mi.Color3f:
        """L̃ at unit world directions ``d``."""
        d = dr.detach(d)
        return self._harmonics(d) + dr.select(d.y > 0, self.step, 0)

    def integral(self, n: mi.Vector3f) -> mi.Color3f:
        """(1/π) ∫_{H(n)} L̃(ω) (n·ω) dω at unit normals ``n`` (differentiable in ``n``)."""
        factors = tuple(a / math.pi for a in SH_COSINE_FACTORS)
        return self._harmonics(n, factors) + self.step * (0.5 * (1 + n.y))
