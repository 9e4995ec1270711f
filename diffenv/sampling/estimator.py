"""Unbiased environment lighting of rough conductors and diffuse surfaces: MIS of techniques.

For a convex object under a distant environment nothing occludes the environment, so the
reflected radiance is L_r(v) = ∫ f(v, l) L(l) (n·l)⁺ dl with no visibility term and no ray
beyond the camera ray. Each *shading sample* draws one direction from the BSDF and one from
every light technique (:class:`~.bright.BrightSampler`: the sun; optionally
:class:`~.environment.EnvironmentSampler`: the whole map) and combines them by multiple
importance sampling, one sample per technique (Veach 1997, "Robust Monte Carlo Methods for
Light Transport Simulation", ch. 9, power β = 2 or balance heuristic):

    L̂ = Σ_t w_t(l_t) f L(l_t) cos / p_t(l_t),   w_t = p_t^β / Σ_s p_s^β.

The BSDF technique covers every direction where f·cos > 0, so the sum is unbiased whatever
the light techniques miss (the sky outside the sun is left to it). ``splits`` shading samples
per camera sample average their estimates (splitting: the camera ray, its intersection and
its normal are paid once); the light techniques may take fewer samples than the BSDF, the
weights counting each technique's samples.

Models: ``rough_mirror`` is Mitsuba's ``roughconductor`` (GGX, ``material="none"``,
:mod:`.ggx`) times ``reflectance``, sampled by visible normals; diffuse is Lambert, ρ/π,
sampled by cosine-weighted directions about the viewer-facing normal (Mitsuba's
``twosided``).

Diffuse surfaces subtract a control variate whose hemispherical integral is known (a horizon
step plus order-2 harmonics of the sky, :mod:`.control`; ``control`` of :func:`estimate`).

Gradients: sampled directions, pdfs and MIS weights are detached; the environment values and
f·cos (a function of n and v) carry gradients, so ∂/∂texels and ∂/∂n of the estimate are
unbiased (f·cos vanishes at the horizon: moving n adds no boundary term).
"""

from __future__ import annotations

from functools import partial
from typing import Callable, Sequence

import drjit as dr
import mitsuba as mi

from .. import _checks
from . import ggx

#: MIS heuristics (Veach 1997, §9.2): ``"power"`` (β = 2) and ``"balance"``.
HEURISTICS = ("power", "balance")
#: Which 2-D sequence (:func:`~.qmc.sample_pair`) each technique reads: the BSDF sample, then
#: one per light technique in order (0 is the camera's sub-pixel offset).
BSDF_PAIR = 1
LIGHT_PAIRS = (2, 3, 4)


def mis_weight(p: mi.Float, others: Sequence[mi.Float], heuristic: str = "power") -> mi.Float:
    """Weight of the technique of density ``p`` against the techniques of densities
    ``others`` (all ≥ 0): 0 where ``p`` is 0, 1 where only ``p`` is positive."""
    if heuristic == "power":
        p, others = dr.square(p), [dr.square(q) for q in others]
    total = p
    for q in others:
        total = total + q
    return dr.select(p > 0, p / dr.select(p > 0, total, 1), 0)


class _Technique:
    """What both BSDF techniques share: the lanes, and which directions the surface lets
    through."""

    def __init__(self, active: mi.Bool, visible: Callable | None):
        self.active = mi.Bool(active)
        self._visible = visible

    def visible(self, d: mi.Vector3f) -> mi.Bool:
        """Whether the environment along (detached) ``d`` reaches the shading point, by the
        caller's ``visible(d)`` (a bumped surface's rules, :mod:`diffenv.render.sampled`);
        everywhere without one."""
        if self._visible is None:
            return mi.Bool(True)
        return mi.Bool(self._visible(d))


class Conductor(_Technique):
    """The GGX conductor's technique at one shading point: sampling and f·cos with its pdf.

    Args:
        n (mi.Vector3f): unit shading normals (world; may carry gradients).
        v (mi.Vector3f): unit directions toward the viewer (world).
        alpha (float | mi.Float): GGX α (Mitsuba's, clamped ≥ 1e-4).
        active (mi.Bool): lanes to shade; n·v ≤ 0 is black (one-sided, like Mitsuba).
        visible (callable | None): ``d -> mi.Bool``, the directions whose environment light
            reaches the point (:meth:`visible`); None: all.
    """

    def __init__(self, n: mi.Vector3f, v: mi.Vector3f, alpha, active: mi.Bool,
                 visible: Callable | None = None):
        self.frame = mi.Frame3f(n)
        self.wi = self.frame.to_local(v)
        self.wi_detached = dr.detach(self.wi)
        self.alpha = dr.detach(mi.Float(alpha))
        super().__init__(mi.Bool(active) & (self.wi_detached.z > 0), visible)
        self._grad = dr.grad_enabled(n) or dr.grad_enabled(v)

    def sample(self, u1: mi.Float, u2: mi.Float):
        """(direction, f·cos/pdf, pdf, valid) of a visible-normal sample; the weight is 0
        where the direction does not leave the surface (the pdf is still the sampler's)."""
        m = ggx.sample_visible_normal(self.wi_detached, self.alpha, u1, u2)
        wo = ggx.reflect(self.wi_detached, m)
        d = dr.detach(dr.normalize(self.frame.to_world(wo)))
        valid = self.active & (wo.z > 0) & self.visible(d)
        if self._grad:        # f·cos / pdf, with f·cos carrying the gradient through n and v
            fcos, pdf = self.evaluate(d)
            return d, dr.select(valid, fcos / dr.select(valid, pdf, 1), 0), pdf, valid
        # the half vector of (wi, wo) is m itself: the pdf D(m)G₁(wi, m)/(4 cos θ_i) needs no
        # second normalisation (ggx.reflection_pdf)
        pdf = dr.select(valid, ggx.ndf(m, self.alpha) * ggx.smith_g1(self.wi_detached, m,
                                                                      self.alpha)
                        / (4 * self.wi_detached.z), 0)
        return d, dr.select(valid, ggx.smith_g1(wo, m, self.alpha), 0), pdf, valid & (pdf > 0)

    def evaluate(self, d: mi.Vector3f):
        """(f·cos, pdf of :meth:`sample`) at world directions ``d``; pdf detached, f·cos 0
        where ``d`` does not leave the surface."""
        wo = self.frame.to_local(d)
        wo_detached = dr.detach(wo)
        valid = self.active & (wo_detached.z > 0)
        h = dr.normalize(self.wi_detached + wo_detached)
        pdf = dr.select(valid, ggx.ndf(h, self.alpha) * ggx.smith_g1(self.wi_detached, h,
                                                                      self.alpha)
                        / (4 * self.wi_detached.z), 0)
        seen = valid & self.visible(d)
        if self._grad:
            return dr.select(seen, ggx.eval_cos(self.wi, wo, self.alpha), 0), pdf
        return dr.select(seen, pdf * ggx.smith_g1(wo, h, self.alpha), 0), pdf


class Lambert(_Technique):
    """The Lambertian technique (f = 1/π; the caller multiplies by ρ) about normal ``n``
    (``visible`` as in :class:`Conductor`)."""

    def __init__(self, n: mi.Vector3f, active: mi.Bool, visible: Callable | None = None):
        self.n = n
        self.frame = mi.Frame3f(dr.detach(n))
        super().__init__(active, visible)

    def sample(self, u1: mi.Float, u2: mi.Float):
        """(direction, f·cos/pdf, pdf, valid): the weight is that of every sampled direction
        (the control variate's hidden part needs it where the environment does not reach,
        :func:`estimate`); ``valid`` also requires that it does."""
        local = mi.warp.square_to_cosine_hemisphere(mi.Point2f(u1, u2))
        d = dr.detach(self.frame.to_world(local))
        pdf = local.z * dr.inv_pi
        sampled = self.active & (pdf > 0)
        valid = sampled & self.visible(d)
        if dr.grad_enabled(self.n):
            fcos = dr.maximum(dr.dot(self.n, d), 0) * dr.inv_pi
            return d, dr.select(sampled, fcos / dr.select(sampled, pdf, 1), 0), pdf, valid
        return d, dr.select(sampled, 1.0, 0.0), pdf, valid

    def evaluate(self, d: mi.Vector3f):
        cosine = dr.maximum(dr.dot(self.n, d), 0)
        pdf = dr.select(self.active, dr.detach(cosine) * dr.inv_pi, 0)
        seen = self.active & self.visible(d)
        return dr.select(seen, cosine * dr.inv_pi, 0), pdf


def estimate(lookup: Callable, bsdf, lights: Sequence, pairs: Callable, splits: int = 1,
             heuristic: str = "power", loop: bool = False,
             light_samples: int | None = None, control=None) -> mi.Color3f:
    """The MIS estimate of ∫ f L cos (module docstring), averaged over ``splits`` samples.

    Args:
        lookup: ``(directions, active) -> mi.Color3f``, the environment's radiance.
        bsdf (Conductor | Lambert): the BSDF technique at the lanes' shading points.
        lights: light techniques (``sample(u1, u2, active) -> (d, pdf)``, ``pdf(d, active)``),
            at most ``len(LIGHT_PAIRS)``.
        pairs: ``(pair, split) -> (u1, u2)``, the 2-D sample of sequence ``pair`` for
            shading sample ``split`` of the lane.
        splits (int): BSDF samples per lane (≥ 1).
        heuristic (str): ``"power"`` or ``"balance"``.
        loop (bool): run the splits as a symbolic loop (one copy of the code in the kernel:
            a kernel that compiles in a fraction of the time) instead of unrolled; only for
            renders without gradients (a differentiated symbolic loop needs its state in
            the loop's arguments).
        light_samples (int | Sequence[int] | None): samples of each light technique per
            lane, 1 … ``splits`` (None: ``splits``, one with each BSDF sample; a sequence:
            one count per technique, in ``lights``' order). Fewer pay where a narrow lobe
            meets the sun in few pixels; the weights count them (Veach's multi-sample
            model, §9.2.2: w_t ∝ (n_t p_t)^β, each technique's sum divided by its n_t).
        control: None, or ``(value, integral)``: a control variate L̃ (``value(d) ->
            mi.Color3f``) and ∫ f·L̃·cos over the whole hemisphere (``integral``, per lane);
            the estimate is then integral + MIS of f·vis·(L − L̃)·cos − the BSDF samples'
            f·(1 − vis)·L̃·cos (:mod:`.control`). Needs a technique whose sample weight is
            not masked by visibility (:class:`Lambert`).
    """
    owner = "estimate()"
    heuristic = _checks.choice(owner, "heuristic", heuristic, HEURISTICS)
    splits = _checks.count(owner, "splits", splits)
    if len(lights) > len(LIGHT_PAIRS):
        raise ValueError(f"{owner}: at most {len(LIGHT_PAIRS)} light techniques, got "
                         f"{len(lights)}")
    counts = _light_counts(owner, light_samples, splits, len(lights))
    if control is not None and not isinstance(bsdf, Lambert):
        raise TypeError(f"{owner}: a control variate needs the Lambert technique (its sample "
                        f"weights cover the directions the environment does not reach), got "
                        f"{type(bsdf).__name__}")
    # Veach's counted weights w_t ∝ (n_t p_t)^β: every density is scaled by its technique's
    # count over the first light technique's (a common factor drops out of the weights), so
    # with equal counts the light densities enter unscaled
    reference = counts[0] if counts else splits
    bsdf_scale = splits / reference
    light_scales = [n / reference for n in counts]
    control_value, control_integral = (None, None) if control is None else control

    def counted(pdf: mi.Float, scale: float) -> mi.Float:
        return pdf if scale == 1 else pdf * scale

    def others_than(k: int | None, d: mi.Vector3f, active: mi.Bool) -> list:
        return [counted(light.pdf(d, active), light_scales[j]) for j, light in enumerate(lights)
                if j != k]

    def bsdf_sample(split) -> mi.Color3f:
        """BSDF sample ``split`` (an int, or the loop's mi.UInt32 counter), MIS-weighted."""
        d, weight, pdf, valid = bsdf.sample(*pairs(BSDF_PAIR, split))
        w = mis_weight(counted(pdf, bsdf_scale), others_than(None, d, valid), heuristic)
        use = valid & (w > 0)
        mis = dr.select(use, weight * w, 0)
        value = lookup(d, use) * mis
        if control is not None:
            # L̃ where the environment reaches (MIS, as L), and where it does not: there the
            # BSDF technique's alone
            hidden = ~valid & (weight != 0)
            value -= control_value(d) * (mis + dr.select(hidden, weight, 0))
        return value

    def technique_sample(k: int, split) -> mi.Color3f:
        """Sample ``split`` of light technique ``k``, MIS-weighted."""
        d, pdf = lights[k].sample(*pairs(LIGHT_PAIRS[k], split), bsdf.active)
        fcos, pdf_bsdf = bsdf.evaluate(d)
        others = [counted(pdf_bsdf, bsdf_scale)] + others_than(k, d, bsdf.active)
        use = (pdf > 0) & (fcos > 0)
        w = mis_weight(counted(pdf, light_scales[k]), others, heuristic) / \
            dr.select(use, pdf, 1)
        radiance = lookup(d, use)
        if control is not None:            # the MIS integrand is L − L̃
            radiance = radiance - control_value(d)
        return radiance * dr.select(use, fcos * w, 0)

    def light_sample(split) -> mi.Color3f:
        """Sample ``split`` of every light technique (equal counts)."""
        total = mi.Color3f(0.0)
        for k in range(len(lights)):
            total += technique_sample(k, split)
        return total

    if all(n == splits for n in counts):
        total = _average(lambda split: bsdf_sample(split) + light_sample(split), splits, loop)
    elif len(set(counts)) == 1:
        total = _average(bsdf_sample, splits, loop) + _average(light_sample, counts[0], loop)
    else:
        total = _average(bsdf_sample, splits, loop)
        for k, n in enumerate(counts):
            total += _average(partial(technique_sample, k), n, loop)
    return total if control is None else total + control_integral


def _light_counts(owner: str, light_samples, splits: int, techniques: int) -> list[int]:
    """Samples per lane of each light technique: ``light_samples`` (None: ``splits``; an int:
    the same for each; a sequence: one per technique), each 1 … ``splits``."""
    if light_samples is None:
        return [splits] * techniques
    if isinstance(light_samples, (list, tuple)):
        if len(light_samples) != techniques:
            raise ValueError(f"{owner}: light_samples must give one count per light technique "
                             f"({techniques}), got {len(light_samples)}: {light_samples!r}")
        counts = [_checks.count(owner, "light_samples", n) for n in light_samples]
    else:
        counts = [_checks.count(owner, "light_samples", light_samples)]
    if any(n > splits for n in counts):
        raise ValueError(f"{owner}: light_samples must be at most splits ({splits}), got "
                         f"{light_samples} (a lane's sample points are splits per technique)")
    return counts if len(counts) == techniques else counts * techniques


def _average(sample: Callable, count: int, loop: bool) -> mi.Color3f:
    """The mean of ``sample(k)`` for k < ``count``: unrolled, or as a symbolic loop."""
    if count == 1:
        return sample(0)
    if loop:
        _, total = dr.while_loop((mi.UInt32(0), mi.Color3f(0.0)),
                                 lambda split, total: split < count,
                                 lambda split, total: (split + 1, total + sample(split)),
                                 label="diffenv shading samples")
    else:
        total = sample(0)
        for split in range(1, count):
            total += sample(split)
    return total * (1.0 / count)


def specular_unbiased(env, lights: Sequence, n: mi.Vector3f, v: mi.Vector3f, alpha,
                      reflectance, pairs: Callable, active: mi.Bool | bool = True,
                      splits: int = 1, heuristic: str = "power",
                      visible: Callable | None = None, loop: bool = False,
                      light_samples: int | None = None) -> mi.Color3f:
    """The radiance a GGX conductor (``reflectance`` × Mitsuba's ``roughconductor``) reflects
    toward ``v`` under ``env`` (an EnvironmentMap, or a ``lookup(d, active)`` callable);
    ``visible`` as in :class:`Conductor`, ``loop`` and ``light_samples`` as in
    :func:`estimate`."""
    bsdf = Conductor(n, v, alpha, mi.Bool(active), visible)
    result = estimate(_lookup_of(env), bsdf, lights, pairs, splits, heuristic, loop,
                      light_samples)
    return dr.select(bsdf.active, mi.Color3f(reflectance) * result, 0)


def diffuse_unbiased(env, lights: Sequence, n: mi.Vector3f, albedo, pairs: Callable,
                     active: mi.Bool | bool = True, splits: int = 1,
                     heuristic: str = "power", visible: Callable | None = None,
                     loop: bool = False, light_samples: int | None = None,
                     control=None) -> mi.Color3f:
    """The radiance of a Lambertian surface (albedo ρ) with viewer-facing normal ``n``;
    ``visible`` as in :class:`Conductor`, ``loop`` and ``light_samples`` as in
    :func:`estimate`; ``control``: None, or ``(value, integral)`` callables of directions
    and of normals (a :class:`~.control.ShControl`'s, scaled like the environment)."""
    bsdf = Lambert(n, mi.Bool(active), visible)
    pair = None if control is None else (control[0], control[1](n))
    result = estimate(_lookup_of(env), bsdf, lights, pairs, splits, heuristic, loop,
                      light_samples, pair)
    return dr.select(bsdf.active, mi.Color3f(albedo) * result, 0)


def _lookup_of(env) -> Callable:
    if callable(env) and not hasattr(env, "lookup"):
        return env
    if not hasattr(env, "lookup"):
        raise TypeError(f"the environment must be an EnvironmentMap or a lookup callable, got "
                        f"{type(env).__name__}")
    return lambda d, active: env.lookup(d, active, assume_unit=True)


__all__ = ["HEURISTICS", "BSDF_PAIR", "LIGHT_PAIRS", "mis_weight", "Conductor", "Lambert",
           "estimate", "specular_unbiased", "diffuse_unbiased"]
