"""The ``"auto"`` defaults of :func:`diffenv.fit.fit`'s prior and smoothness: by what the views see.

The coverage-weighted diffusion prior (:mod:`diffenv.fit.prior`) pulls a texel towards its
neighbours where its pixels' footprints span several texels. Behind a mirror that is a lat-long
pole row or the rim; behind a rough conductor whose lobes are wide (GGX α ≥
:data:`WIDE_LOBE_ALPHA`: at α = 0.2 the reflected lobe is ~15° wide at half maximum) nearly
every texel of a 6×128² cube is finer than every footprint that sees it, so the prior diffuses
the whole map and blurs its edges (a sky's horizon). An edge-keeping total-variation term
(Rudin, Osher & Fatemi 1992) holds the walk of the weakly constrained patterns instead and
lets the data keep the edge. Measured on a sunless 6×128² sky from 12 Mitsuba views of an
α = 0.2 sphere, 600 iterations (experiments/fit_envmap.py, docs/conventions.md §11): the
prior and no TV 16.9 dB over the seen texels after a best of 22.0; TV 0.03 and no prior
28.0 dB, no fall; TV 0.01 / 0.1 without the prior 26.6 / 25.9 dB *(development)*; at
α = 0.1 and 0.5 (300 iterations) TV without the prior 28.3 and 21.2 dB, the prior alone 22.0
and 17.7 dB, falling 2.65 and 0.96 dB after its best. Under a sun the targets' mean square
is the highlight's: the relative weight then keeps the halo a fit from a flat map grows
without TV out of the sky, and holds the sky near where it starts (docs/conventions.md §11,
README); after ``init="sun"`` (:mod:`.sun`) it is the sky's scale instead (below).

The data term. Under a sun the renders' noise is the highlight's: at 1 spp a pixel's
standard deviation is 4.8–12 % of its value whatever its brightness, so the highlight's
pixels carry nearly all the variance (the sky study's α = 0.2 sphere: its 7 % of the pixels,
99 %; ``experiments/fit_envmap.py --sky-noise``), and
through ρ'(x₁) = 2(x₁ − y) of the decorrelated L2 gradient (:mod:`.loss`) that noise reaches
every texel within a lobe of the sun. Adam's step is ≈ lr whatever a gradient's size, so
the texels that such noise dominates walk; at the finest level of a 6×128² cube they walk
off faster than the data hold them (the sky study, ``experiments/fit_envmap.py --sky
--sky-alpha 0.2``, from ``init="sun"`` with L2: the sky PSNR peaks at 25.4 dB at 32² and
ends at 21.7 dB). Weighing each pixel by the inverse of its noise's variance is the
least-squares estimator's efficient weighting (Aitken 1935); with a noise proportional to
the value that is the relative MSE (Lehtinen et al. 2018): with it the same fit climbs
through every level to 28.0 dB, the sunless fit's score, with no fall over the seen texels
either. A start that put the sun in (``init="sun"``) is what makes that weighting safe:
from a flat start the relative loss lets the texels around a far too dark sun make up its
highlight (:mod:`.sun`; the sky study at lr 0.2: −31 dB).

So ``"auto"`` resolves to

* when every object of the scene is a ``rough_mirror`` with α ≥ :data:`WIDE_LOBE_ALPHA` and
  only the environment is fitted: no coverage prior, and TV on the environment with the weight
  :data:`WIDE_LOBE_TV` times the data term of a black render (for L2 the targets' mean
  square: 0.2 × 0.16 ≈ 0.03 on that sky, and the same balance of data and prior for a sky
  k times as bright, :func:`diffenv.fit.params.scaled_smoothness`); with ``init="sun"``
  that black render is compared with the targets clipped to their median pixel
  (:func:`diffenv.fit.sun.clipped_views`: the sky's scale, not the sun's highlight);
* otherwise: the prior at :data:`~diffenv.fit.prior.DEFAULT_RATE` and no smoothness term
  (mirrors, diffuse objects, height maps: the measured defaults of the other studies);
* ``loss``: ``"relative"`` under wide lobes from ``init="sun"``, else ``"l2"`` (every fit
  measured before; behind a mirror the relative loss put the sun 3.9 % off, L2 0.1 %:
  ``experiments/results/fit_envmap_sky128.md``).

An explicit ``loss``, ``smoothness`` or ``coverage_prior`` (None included) is kept as given.
"""

from __future__ import annotations

import numbers

from .prior import DEFAULT_RATE

__all__ = ["AUTO", "WIDE_LOBE_ALPHA", "WIDE_LOBE_TV", "SUN_LOSS", "is_auto", "wide_lobes",
           "loss_for", "coverage_prior_for", "smoothness_for"]

#: The value of ``loss``, ``smoothness`` and ``coverage_prior`` that asks for this module's
#: choice.
AUTO = "auto"
#: GGX α from which a rough conductor's lobes are wide enough that the prior blurs the map.
WIDE_LOBE_ALPHA = 0.1
#: The environment's TV weight under wide lobes, relative to the data term of a black render.
WIDE_LOBE_TV = 0.2
#: The data term of ``"auto"`` under wide lobes from ``init="sun"`` (module docstring).
SUN_LOSS = "relative"


def is_auto(value) -> bool:
    """Whether ``value`` asks for this module's choice (``"auto"``)."""
    return isinstance(value, str) and value == AUTO


def wide_lobes(scene, names: list[str]) -> bool:
    """Whether ``"auto"`` chooses TV without the prior: the fitted ``names``
    (:func:`~.params.check_names`'s list) are only ``"environment"`` and every object of the
    Scene is a ``rough_mirror`` of α ≥ :data:`WIDE_LOBE_ALPHA` (module docstring)."""
    objects = list(scene.objects)
    # a malformed alpha is the renderer's to refuse (with its message): here it is not wide
    return (names == ["environment"] and len(objects) > 0
            and all(o.material.kind == "rough_mirror"
                    and isinstance(o.material.alpha, numbers.Real)
                    and o.material.alpha >= WIDE_LOBE_ALPHA for o in objects))


def loss_for(value, wide: bool, sun: bool):
    """``loss`` with ``"auto"`` resolved: :data:`SUN_LOSS` under wide lobes (``wide``) from
    ``init="sun"`` (``sun``), else ``"l2"``; any other value unchanged (checked by
    :class:`~.settings.Optimisation`)."""
    if not is_auto(value):
        return value
    return SUN_LOSS if wide and sun else "l2"


def coverage_prior_for(value, wide: bool):
    """``coverage_prior`` with ``"auto"`` resolved (None under wide lobes, else the default
    rate); any other value unchanged (checked by :class:`~.settings.Optimisation`)."""
    if not is_auto(value):
        return value
    return None if wide else DEFAULT_RATE


def smoothness_for(value, wide: bool, black_scale):
    """``smoothness`` with ``"auto"`` resolved: ``{"environment": ("tv", WIDE_LOBE_TV ×
    black_scale())}`` under wide lobes (``black_scale``: a callable, evaluated only then; 0
    for black targets, a zero weight, i.e. no term), else None; any other value unchanged."""
    if not is_auto(value):
        return value
    return {"environment": ("tv", WIDE_LOBE_TV * black_scale())} if wide else None
