"""Samplers built once per environment and reused while its texels are unchanged.

A sampler (:class:`~.bright.BrightSampler`, :class:`~.environment.EnvironmentSampler`) reads
the map's data when it is built; :func:`cached` returns the one built for the same map
object, data tensor (identity *and* Dr.Jit variable index: an in-place write or an optimiser
step gives a new index), frame, filter, options and Mitsuba variant. An entry holds the
tensor, so its ``id`` cannot be reused by another while the entry lives; the last
:data:`CACHE_SIZE` entries are kept.
"""

from __future__ import annotations

from collections import OrderedDict

import drjit as dr
import mitsuba as mi

from ..maps.base import EnvironmentMap

__all__ = ["CACHE_SIZE", "SKY_RESOLUTION", "cached", "clear_sampler_cache", "bright_sampler",
           "sky_sampler", "sh_control", "environment_radiance"]

#: Samplers kept (least recently used dropped first).
CACHE_SIZE = 8
#: Face resolution of the sky technique's cells (:func:`sky_sampler`): ~5.6° cells, what a
#: sky's large-scale variation (its horizon, the gradient to the zenith) needs.
SKY_RESOLUTION = 16

_CACHE: "OrderedDict[tuple, tuple]" = OrderedDict()


def clear_sampler_cache() -> None:
    """Forget every cached sampler (and the tensors they keep alive)."""
    _CACHE.clear()


def cached(kind: type, env: EnvironmentMap, *options, differentiable: bool = False):
    """``kind(env, *options)``, reused while ``env``'s data is unchanged (module docstring).

    ``differentiable``: the object holds values computed from the texels (not only detached
    sampling tables), so for a grad-enabled tensor it is built anew on every call.
    """
    if not isinstance(env, EnvironmentMap):
        raise TypeError(f"{kind.__name__}: env must be an EnvironmentMap, got "
                        f"{type(env).__name__}")
    data = env.data
    if differentiable and dr.grad_enabled(data):
        # Built from the tensor's current AD graph, which a backward pass consumes: never
        # kept for a later call.
        return kind(env, *options)
    key = (kind.__name__, mi.variant(), id(env), type(env).__name__, id(data),
           data.array.index, tuple(env.to_world.ravel()), env.filter, options)
    entry = _CACHE.get(key)
    if entry is not None and entry[0] is data:
        _CACHE.move_to_end(key)
        return entry[1]
    sampler = kind(env, *options)
    _CACHE[key] = (data, sampler)
    while len(_CACHE) > CACHE_SIZE:
        _CACHE.popitem(last=False)
    return sampler


def bright_sampler(env: EnvironmentMap, threshold: float | None = None):
    """The cached :class:`~.bright.BrightSampler` of ``env`` (default threshold)."""
    from .bright import BRIGHT_THRESHOLD, BrightSampler
    return cached(BrightSampler, env, BRIGHT_THRESHOLD if threshold is None else threshold)


def sky_sampler(env: EnvironmentMap):
    """The cached *sky technique* of ``env``: an
    :class:`~.environment.EnvironmentSampler` over the world-frame cube grid of
    :data:`SKY_RESOLUTION`² faces, each cell weighted by the lookup at its centre, that never
    draws the sun's cells (``sun_fraction`` 0: the bright sampler covers them). A coarse
    density is all it needs to be: it is one of the techniques MIS combines
    (:mod:`.estimator`), so any density that agrees with its own samples leaves the
    estimate unbiased, and its job is the sky's large-scale structure, which a GGX lobe's
    tails reach and BSDF sampling rarely visits."""
    from .environment import SUN_THRESHOLD, EnvironmentSampler
    return cached(EnvironmentSampler, env, 0.0, SUN_THRESHOLD, 1, SKY_RESOLUTION, False)


def sh_control(env: EnvironmentMap, cutoff: float | None):
    """The cached :class:`~.control.ShControl` of ``env`` with ``cutoff``."""
    from .control import ShControl
    return cached(ShControl, env, cutoff)


def environment_radiance(env: EnvironmentMap):
    """The cached :class:`~.texels.Radiance` of ``env`` (its lookup, faster for cube maps)."""
    from .texels import Radiance
    return cached(Radiance, env, differentiable=True)
