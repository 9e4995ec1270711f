"""Unbiased Monte Carlo lighting by an environment map: samples, samplers, estimators.

The renderer's ``estimator="unbiased"`` (:mod:`diffenv.render.sampled`) shades rough mirrors
(Mitsuba's ``roughconductor``, GGX) and environment-lit diffuse objects with these parts::

    radiance = environment_radiance(env)          # env.lookup, faster for cube maps
    bright = bright_sampler(env)                  # the sun's own distribution (cached)
    sky = sky_sampler(env)                        # the sky without the sun, coarse cells
    sequence = qmc.PixelSequence(pixel, sample, spp, seed)
    rgb = specular_unbiased(radiance, (bright, sky), n, v, alpha, colour, sequence.pair)
    rgb = diffuse_unbiased(radiance, (bright,), n_facing, albedo, sequence.pair)

A convex object under a distant environment needs no ray beyond the camera ray, so a
shading sample costs two environment lookups; the estimate and its gradients with respect
to the texels (and to n) are unbiased.

Modules: :mod:`.qmc` (Owen-scrambled, shuffled Sobol points per pixel, Burley 2020,
"Practical Hash-based Owen Scrambling", JCGT 9(4)); :mod:`.bright` (the bright texels'
distribution); :mod:`.environment` (luminance × solid-angle importance sampling of the whole
map, after Pharr, Jakob & Humphreys, "Physically Based Rendering", infinite area lights);
:mod:`.sky` (the sky without its sun on coarse cells, rough conductors' third technique);
:mod:`.ggx` (visible-normal sampling, Heitz 2018, JCGT 7(4)); :mod:`.estimator` (multiple
importance sampling, Veach 1997, ch. 9); :mod:`.texels` (the map's lookup for the
estimators); :mod:`.cache` (one sampler per map data).
"""

from . import ggx, qmc
from .bright import BrightSampler
from .cache import bright_sampler, clear_sampler_cache, environment_radiance, sky_sampler
from .environment import EnvironmentSampler, environment_sampler
from .sky import SkySampler
from .estimator import (Conductor, Lambert, diffuse_unbiased, estimate, mis_weight,
                        specular_unbiased)
from .texels import Radiance

__all__ = ["qmc", "ggx", "BrightSampler", "bright_sampler", "sky_sampler", "SkySampler",
           "EnvironmentSampler",
           "environment_sampler", "environment_radiance", "clear_sampler_cache", "Radiance",
           "Conductor", "Lambert", "estimate", "specular_unbiased", "diffuse_unbiased",
           "mis_weight"]
