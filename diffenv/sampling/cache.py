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
from .sky import SKY_RESOLUTION

__all__ = ["CACHE_SIZE", "SKY_RESOLUTION", "cached", "clear_sampler_cache", "bright_sampler",
           "sky_sampler", "sh_control", "environment_radiance"]

#: Samplers kept (least recently used dropped first).
CACHE_SIZE = 8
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
    """The cached *sky technique* of ``env`` (:class:`~.sky.SkySampler`: the map without
    its sun on the world-frame cube grid of :data:`~.sky.SKY_RESOLUTION`² faces)."""
    from .environment import SUN_THRESHOLD
    from .sky import SkySampler
    return cached(SkySampler, env, SKY_RESOLUTION, SUN_THRESHOLD)


def sh_control(env: EnvironmentMap, cutoff: float | None):
    """The cached :class:`~.control.ShControl` of ``env`` with ``cutoff``."""
    from .control import ShControl
    return cached(ShControl, env, cutoff)


def environment_radiance(env: EnvironmentMap):
    """The cached :class:`~.texels.Radiance` of ``env`` (its lookup, faster for cube maps)."""
    from .texels import Radiance
    return cached(Radiance, env, differentiable=True)
