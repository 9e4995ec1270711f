"""``init="sun"``: an environment fit behind glossy objects that puts the sun in first, alone.

Why. Through a rough conductor (GGX α = 0.2: lobes ~15° wide) every texel within a lobe's
width of the sun explains the sun's highlight almost as well as the sun's own texels. From
a flat start the sun is ~10⁴ times too dark, and log-radiance Adam moves every texel under
the highlight by about the learning rate per step, whatever its gradient's size (Kingma &
Ba 2015, §2.1): the texels around the sun rise with it and form a halo that the data
barely push back (the sky study, ``experiments/fit_envmap.py --sky --sky-alpha 0.2``: sky
PSNR −7 to −17 dB). Started from the true sun disk in a flat sky, the same fit has no halo
and a sun 3 % off is put right within 20 iterations: the halo is the price of a start whose
sun is far too dark. So the start is built in three steps:

1. **Where.** The targets are back-projected (:func:`~.coverage.backproject`) through
   mirror copies of the scene's objects, which send each pixel to its mirror direction: a
   glossy highlight lands around the sun's. The sun's direction is the luminance-weighted
   mean direction of the texels above :data:`PEAK_SHARE` of the brightest one.
2. **The sky's level.** The median of the targets' pixels (channel by channel, where their
   masks keep them): the sun's highlight covers few of them (the sky study: 0.22, 0.35,
   0.71 against the true sky's median texel 0.17, 0.32, 0.76; the back-projection's median,
   0.47, 0.54, 0.81, carries the highlight spread by the lobes; development measurements).
3. **The sun alone.** A short :func:`~diffenv.fit.fit` in which only the texels within
   :data:`CAP_DEGREES` (and :data:`CAP_TEXELS` texel spacings) of that direction move
   (``fixed`` holds the rest at the level; no smoothness, no prior, one level,
   :data:`SUN_LR` for :data:`SUN_ITERATIONS`): the sun's power and shape come in while no
   other texel can stand in for it.

The caller's fit then starts from that map with its own settings (behind wide lobes its
``"auto"`` loss is the relative MSE, which weighs the highlight's noisy pixels down:
:mod:`.auto`; the sun's phase uses the same loss). ``"auto"`` smoothness
(:mod:`.auto`) is relative to the data term of a black render, which under a sun is the
highlight's and holds the sky still; with ``init="sun"`` it is taken against the targets
clipped to their median pixel (:func:`clipped_views`: 0.2 × 0.13 = 0.026 on the sky study,
a development measurement, next to the 0.03 measured there).
"""

from __future__ import annotations

import copy
import dataclasses
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from .. import tonemap
from ..scene import Material
from .coverage import backproject
from .params import resolve_parameter

__all__ = ["CAP_DEGREES", "CAP_TEXELS", "SUN_ITERATIONS", "SUN_LR", "PEAK_SHARE",
           "sun_direction", "sun_cap", "clipped_views", "sun_start"]

#: Radius of the cap of texels the sun's fit moves: the 2° seed sun, its rim and a few
#: texels of a 128² face for the direction's error (0.3° measured) and the glow.
CAP_DEGREES = 6.0
#: ... and at least this many median spacings of neighbouring texel centres, so that a coarse
#: map's cap holds a few texels.
CAP_TEXELS = 2.5
#: Iterations and learning rate of the sun's fit: log-radiance Adam climbs ≈ lr per step,
#: and ln(2·10⁴ / 0.5) ≈ 10.6 needs ~55 steps at 0.2; the rest settles the shape.
SUN_ITERATIONS = 150
SUN_LR = 0.2
#: Texels of the mirror back-projection above this share of its brightest texel locate
#: the sun.
PEAK_SHARE = 0.5
#: Channels of a target pixel (targets are linear RGB, :class:`~diffenv.fit.targets.Target`).
_CHANNELS = 3
#: Materials a pixel's mirror direction means something for.
_REFLECTORS = ("mirror", "rough_mirror")


def _mirrored(scene):
    """A copy of ``scene`` whose mirrors and rough conductors are perfect mirrors (the
    objects' other materials kept); refused when it has none."""
    if not any(o.material.kind in _REFLECTORS for o in scene.objects):
        raise ValueError("fit(): init 'sun' finds the sun in the reflections of mirror or "
                         "rough_mirror objects; the scene has none (materials: "
                         f"{sorted({o.material.kind for o in scene.objects})})")
    mirrored = copy.copy(scene)
    mirrored.objects = [dataclasses.replace(o, material=Material("mirror"))
                        if o.material.kind in _REFLECTORS else o for o in scene.objects]
    return mirrored


def sun_direction(scene, name: str, views, spp: int) -> tuple[np.ndarray, np.ndarray]:
    """(the sun's map-frame unit direction, the mirror back-projection it was found in,
    shaped like the map's data) for environment ``name`` of ``scene`` from the fit's ``views``
    (:class:`~diffenv.fit.targets.View`), module docstring step 1."""
    mirrored = _mirrored(scene)
    projected = backproject(mirrored, name, views, spp)
    env, _ = resolve_parameter(scene, name)
    luminance = tonemap.luminance(projected)
    peak = luminance >= PEAK_SHARE * luminance.max()
    directions = env.texel_directions()
    mean = (directions[peak] * luminance[peak][:, None]).sum(axis=0)
    norm = np.linalg.norm(mean)
    if not norm > 0:
        raise ValueError("fit(): init 'sun' found no bright direction in the targets (their "
                         "back-projection is black)")
    return mean / norm, projected


def sun_cap(env, direction, degrees: float = CAP_DEGREES) -> np.ndarray:
    """Texels of ``env`` whose centre lies within ``degrees`` (and :data:`CAP_TEXELS` median
    spacings of neighbouring texel centres) of the map-frame unit ``direction`` (bool, the
    data shape without channels)."""
    directions = env.texel_directions()
    neighbours = np.sum(directions[..., 1:, :] * directions[..., :-1, :], axis=-1)
    spacing = float(np.median(np.arccos(np.clip(neighbours, -1, 1))))
    radius = max(math.radians(degrees), CAP_TEXELS * spacing)
    return directions @ np.asarray(direction, np.float64) > math.cos(radius)


def _median_pixel(views) -> np.ndarray:
    """The median of the views' target pixels per channel, over the pixels their masks keep
    (module docstring step 2)."""
    kept = []
    for view in views:
        pixels = np.asarray(view.target.numpy(), np.float64).reshape(-1, _CHANNELS)
        if view.mask is not None:
            pixels = pixels[np.asarray(view.mask.numpy()).reshape(-1, _CHANNELS)[:, 0] > 0]
        kept.append(pixels)
    return np.median(np.concatenate(kept), axis=0)


def clipped_views(views) -> list:
    """The ``views`` with every target pixel clipped to the targets' median pixel (channel by
    channel; masks and weights kept): targets without the sun's highlight, whose black data
    term is the scale of ``"auto"``'s TV weight under ``init="sun"`` (module docstring)."""
    level = mi.Float(_median_pixel(views).astype(np.float32))
    clipped = []
    for view in views:
        entry = dr.arange(mi.UInt32, dr.width(view.target)) % _CHANNELS
        clipped.append(dataclasses.replace(view, target=dr.minimum(
            view.target, dr.gather(mi.Float, level, entry))))
    return clipped


def sun_start(scene, name: str, targets, views, optimisation) -> np.ndarray:
    """The start map of ``init="sun"`` (module docstring) for environment ``name``, from the
    caller's ``targets`` (as given to :func:`~diffenv.fit.fit`), their checked ``views`` and
    the caller's :class:`~.settings.Optimisation` (loss, spp, seed, sampling)."""
    from . import fit                      # the package's fit(): this module is its part
    direction, projected = sun_direction(scene, name, views, optimisation.spp)
    env, _ = resolve_parameter(scene, name)
    level = _median_pixel(views)
    start = np.broadcast_to(np.maximum(level, 1e-6), projected.shape).astype(np.float32)
    # a copy of the map: the sub-fit writes its result into the map it fits
    result = fit(scene.replace(parameters={name: env.data}), targets, params=[name],
                 iterations=SUN_ITERATIONS, lr=SUN_LR, loss=optimisation.loss,
                 spp=optimisation.spp, seed=optimisation.seed,
                 views_per_iteration=optimisation.views_per_iteration, init={name: start},
                 smoothness=None, levels=1, coverage_prior=None,
                 fixed={name: ~sun_cap(env, direction)}, jitter=optimisation.jitter,
                 decorrelate=optimisation.decorrelate, checkpoint_interval=None,
                 comparison=False)
    return np.asarray(result.params[name].numpy(), np.float32).reshape(projected.shape)
