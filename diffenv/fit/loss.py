"""The fit's objective: data terms, decorrelated gradients and the gradient guard.

Per target, with mask weights w, target weight c, x the render and y the target, the data term
is the mask-weighted mean over pixels and channels, ``c · Σ w·ρ(x, y) / Σ w``, of

* ``"l2"``: (x − y)²;  ``"l1"``: |x − y|;
* ``"relative"``: (x − y)² / (y² + 0.01), the relative MSE of HDR denoising (Lehtinen et al.
  2018, "Noise2Noise", §4: the offset keeps dark pixels from dominating);
* ``"log"``: (log(1 + x) − log(1 + y))², which compresses the sun of an HDR target;

averaged over the views an iteration uses (the smoothness term is added by
:func:`diffenv.fit.params.smoothness_loss`).

Decorrelated gradients: with jittered samples each view is rendered twice per iteration, as
Mitsuba's ``mi.render`` does with ``seed`` and ``seed_grad`` (Mitsuba 3.9,
``python/util.py``, which refuses seed_grad == seed "to ensure unbiased gradient
computation"): a primal image x₁ (no AD) gives the loss value and ρ'(x₁), an independent
image x₂ carries the derivative, so the step follows ρ'(x₁)·∂x₂/∂θ. For L2 its expectation is
exactly the gradient of (E x − y)². Back-propagating through the *same* samples instead gives
the gradient of E[(x − y)²] = (E x − y)² + Var x: the fit then also minimises the render's
per-pixel variance and flattens the map across every edge a pixel footprint straddles
(experiments/fit_envmap.py measures both). ``decorrelate=False`` restores the shared,
cheaper, biased estimator; without jitter the samples are deterministic and one render is used.

NaN and Inf never reach the parameters: :func:`guard_gradient` sets non-finite gradient
entries to 0 and clamps the rest to ±1e18, so the squared gradient in Adam's second moment
stays finite in float32 (1e36 < 3.4e38) and m/sqrt(v) cannot become inf/inf; Adam's step is
then bounded by ≈ lr per entry, and the projection of :mod:`diffenv.fit.params` keeps every
parameter in its finite box.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import drjit as dr
import mitsuba as mi

from .targets import View, render_seed, render_view

if TYPE_CHECKING:
    from .settings import Optimisation

__all__ = ["LOSSES", "RELATIVE_EPSILON", "GRADIENT_LIMIT", "data_term", "data_loss",
           "black_data_term", "decorrelated", "guard_gradient"]

LOSSES = ("l2", "l1", "relative", "log")
#: Relative-MSE denominator offset (Noise2Noise §4).
RELATIVE_EPSILON = 0.01
#: Gradient entries are clamped to ±GRADIENT_LIMIT: its square (1e36) is finite in float32.
GRADIENT_LIMIT = 1e18


def data_term(loss: str, image: mi.TensorXf, view: View) -> mi.Float:
    """The data term ρ of one rendered ``image`` against its ``view`` (module docstring)."""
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


def black_data_term(loss: str, views: list[View]) -> float:
    """The mean data term of a black render over all ``views`` (a host float): the scale of
    ``smoothness_scale="targets"`` (:func:`diffenv.fit.params.scaled_smoothness`)."""
    total = mi.Float(0.0)
    for view in views:
        total = total + data_term(loss, mi.TensorXf(dr.zeros(mi.Float, dr.width(view.target))),
                                  view)
    return float((total * (1.0 / len(views))).numpy()[0])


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


def data_loss(scene, views: list[View], chosen: list[int], optimisation: Optimisation,
              iteration: int) -> mi.Float:
    """The mean data term over the views ``chosen`` for ``iteration``, rendered from ``scene``
    with the seeds of :func:`diffenv.fit.targets.render_seed` (decorrelated if configured)."""
    o = optimisation
    data = mi.Float(0.0)
    for j in chosen:
        image = render_view(scene, views[j], o.spp, render_seed(o.seed, iteration, j), o.jitter)
        if o.decorrelate:
            with dr.suspend_grad():
                primal = render_view(scene, views[j], o.spp,
                                     render_seed(o.seed, iteration, j, "primal"))
            image = decorrelated(image, primal)
        data = data + data_term(o.loss, image, views[j])
    return data * (1.0 / len(chosen))


def guard_gradient(theta: mi.TensorXf) -> mi.UInt32:
    """Sanitise the gradient of ``theta`` in place (module docstring).

    Non-finite entries become 0; finite ones are clamped to ±:data:`GRADIENT_LIMIT`. Returns the
    number of non-finite entries replaced, as a width-1 device array (no host sync).
    """
    grad = dr.grad(theta)
    finite = dr.isfinite(grad)
    count = mi.UInt32(dr.count(~finite.array))
    grad = dr.select(finite, grad, 0)
    dr.set_grad(theta, dr.fmin(dr.fmax(grad, -GRADIENT_LIMIT), GRADIENT_LIMIT))
    return count
