"""Frozen renders: a repeated render replays its recorded kernels without tracing (``dr.freeze``).

Tracing a render (building its Dr.Jit IR in Python) costs about a millisecond, more than the
kernel of a small image. :func:`frozen_render` runs a render's body under ``dr.freeze``, so
that a later call with the same *plan* replays the recorded kernels with new inputs.

What a recording may depend on, and how each is handled:

* every Python value the body reads (camera, materials, spp, options, the sizes and flags of
  the maps and of the lighting objects): :func:`fingerprint` turns them into the plan, a key;
  each plan has a frozen function of its own (so many scenes are not "re-recordings");
* every Dr.Jit array reachable from them (map texels, sampler tables, prefiltered levels):
  collected by the same walk and passed as arguments, so a replay reads their current
  contents; the seed is an argument too (``mi.UInt32``), and so is a Mitsuba scene.

What must not happen to a recording: Python's cyclic garbage collector is paused while one is
made (:func:`_recorded_call`: what it frees could abort the process), and
``dr.flush_kernel_cache`` drops diffenv's recordings before the kernels they would run
(:func:`_dropping_recordings_first`). A plan whose recording raised, or that was recorded
:data:`RERECORDS` times, is traced from then on: the same image, without the replay's saving.

Not frozen: calls whose arrays carry gradients (the AD graph is built by tracing), host-side
assembly (``to_numpy``) and progress bars; and a plan's first call, so one-off renders (an
animation frame with a new light angle, a fit's changing parameters) never pay a recording.
"""

from __future__ import annotations

import dataclasses
import functools
import gc
import hashlib
import types
import weakref
from collections import OrderedDict
from typing import Callable

import drjit as dr
import mitsuba as mi
import numpy as np

from .conditional import plain_shading_requested, skipping_inactive_lanes

__all__ = ["fingerprint", "frozen_render", "RECORDINGS", "RERECORDS", "clear_frozen",
           "recordings", "Described"]

#: Plans whose recordings are kept (least recently used dropped first).
RECORDINGS = 16
#: Recordings one plan may make (new input layouts, failed dry runs) before it is traced from
#: then on: a plan whose inputs change form on every call gains nothing from a recording.
RERECORDS = 4
#: Attributes the walk skips: caches that do not change what a render computes, and the
#: reference's settings (read only by the path tracer).
_SKIPPED = {"_mitsuba_cache", "path", "source", "reference"}

#: plan (a fingerprint) -> [calls so far, whether it is traced from now on]
_SEEN: "OrderedDict[tuple, list]" = OrderedDict()
#: plan -> its frozen function, for the RECORDINGS plans used last
_RECORDED: "OrderedDict[tuple, dr.detail.FrozenFunction]" = OrderedDict()
#: Recordings made since the last clear_frozen() (:func:`recordings`)
_MADE = [0]
#: Fingerprints of objects that never change after they are built (classes that set
#: ``_diffenv_stable = True``, :func:`_stable_fingerprint`).
_STABLE: dict = {}


class _Registry:
    """Where the body being recorded waits. ``dr.freeze`` inspects the globals a frozen
    function reads, and a plain object (not a PyTree) is compared by identity, so holding the
    body here, not in a dict it would traverse, keeps a new body from forcing a re-record."""

    body = None


_CURRENT = _Registry()


class Described:
    """A part of a state already walked by :func:`fingerprint` (its description and arrays),
    so a caller that needed the description first does not walk it twice."""

    def __init__(self, description, arrays: list):
        self.description, self.arrays = description, list(arrays)


def fingerprint(value, arrays: list, _active: set | None = None):
    """A hashable description of everything in ``value`` that a trace can read; every
    Dr.Jit array found is appended to ``arrays`` (and described by type and shape)."""
    active = set() if _active is None else _active
    kind = _KINDS.get(type(value))
    if kind is None:
        kind = _KINDS[type(value)] = _kind_of(type(value))
    if kind is _PLAIN:
        return value
    if kind is _DESCRIBED:
        arrays.extend(value.arrays)
        return value.description
    if kind is _STABLE_OBJECT:
        return _stable_fingerprint(value, arrays, active)
    if kind is _JIT:
        arrays.append(value)
        return (type(value).__name__, tuple(dr.shape(value)))
    if kind is _MITSUBA_SCENE:
        arrays.append(value)
        return ("mi.Scene", id(value))
    if kind is _SCALAR_ARRAY:
        return (type(value).__name__, str(value))
    if kind is _NDARRAY:
        return ("ndarray", value.shape, str(value.dtype),
                hashlib.sha1(np.ascontiguousarray(value).tobytes()).hexdigest())
    if kind is _NUMPY_SCALAR:
        return value.item()
    if kind is _CALLABLE:
        return ("callable", id(value))
    if kind is _OTHER:
        return (type(value).__qualname__, repr(value))
    if id(value) in active:
        return ("cycle", type(value).__name__)
    active.add(id(value))
    try:
        if kind is _SEQUENCE:
            return (type(value).__name__,) + tuple(fingerprint(v, arrays, active)
                                                   for v in value)
        if kind is _MAPPING:
            return ("dict",) + tuple((repr(k), fingerprint(v, arrays, active))
                                     for k, v in sorted(value.items(), key=lambda i: repr(i[0])))
        fields = vars(value) if hasattr(value, "__dict__") else {
            f.name: getattr(value, f.name) for f in dataclasses.fields(value)}
        return (type(value).__qualname__,) + tuple(
            (name, fingerprint(v, arrays, active)) for name, v in sorted(fields.items())
            if name not in _SKIPPED)
    finally:
        active.discard(id(value))


# How fingerprint() describes a value, decided once per type (a render walks ~100 values,
# and a chain of isinstance tests per value was most of its Python overhead).
(_PLAIN, _DESCRIBED, _STABLE_OBJECT, _JIT, _MITSUBA_SCENE, _SCALAR_ARRAY, _NDARRAY,
 _NUMPY_SCALAR, _CALLABLE, _OTHER, _SEQUENCE, _MAPPING, _FIELDS) = (
    "plain", "described", "stable", "jit", "mitsuba scene", "scalar array", "ndarray",
    "numpy scalar", "callable", "other", "sequence", "mapping", "fields")
_KINDS: dict = {}


def _kind_of(cls: type) -> str:
    if cls is type(None) or issubclass(cls, (bool, int, float, str, bytes)):
        return _PLAIN
    if issubclass(cls, Described):
        return _DESCRIBED
    if getattr(cls, "_diffenv_stable", False):
        return _STABLE_OBJECT
    if issubclass(cls, mi.Scene):
        return _MITSUBA_SCENE
    if dr.is_array_v(cls):
        return _JIT if dr.is_jit_v(cls) else _SCALAR_ARRAY
    if issubclass(cls, np.ndarray):
        return _NDARRAY
    if issubclass(cls, (np.integer, np.floating, np.bool_)):
        return _NUMPY_SCALAR
    if issubclass(cls, (list, tuple)):
        return _SEQUENCE
    if issubclass(cls, dict):
        return _MAPPING
    if issubclass(cls, (types.FunctionType, types.BuiltinFunctionType, types.MethodType,
                        functools.partial)):
        return _CALLABLE
    if dataclasses.is_dataclass(cls) or "__dict__" in dir(cls):
        return _FIELDS
    return _OTHER


def _stable_fingerprint(value, arrays: list, active: set):
    """:func:`fingerprint` of an object whose class sets ``_diffenv_stable = True``: its
    instances never change after ``__init__`` (diffenv's samplers and lighting tables are
    rebuilt, never modified), so each is walked once; an entry lives as long as its object
    (a weak reference), so a fit's per-iteration samplers are not kept alive by it. A
    render's Python overhead is part of its time."""
    key = id(value)
    entry = _STABLE.get(key)
    if entry is None or entry[0]() is not value:
        own: list = []
        description = (type(value).__qualname__,) + tuple(
            (name, fingerprint(v, own, active)) for name, v in sorted(vars(value).items())
            if name not in _SKIPPED)
        entry = _STABLE[key] = (weakref.ref(value), description, own)
        weakref.finalize(value, _STABLE.pop, key, None)
    arrays.extend(entry[2])
    return entry[1]


def _replay(arrays: list, seed: mi.UInt32):
    # Runs only while recording: the body is the one of this frozen function's plan.
    return _CURRENT.body(seed)


def _release(plan=None) -> None:
    """Drop the recordings of ``plan`` (None: of every plan) now, not when the last
    reference to its frozen function goes (one could linger in a traceback)."""
    for key in list(_RECORDED) if plan is None else [plan]:
        frozen = _RECORDED.pop(key, None)
        if frozen is not None:
            frozen.clear()


def clear_frozen() -> None:
    """Forget which plans were seen and drop every recording (the next call of any plan is
    traced unfrozen, the one after it recorded anew)."""
    _release()
    _SEEN.clear()
    _STABLE.clear()
    _MADE[0] = 0


def recordings() -> int:
    """How many recordings were made since :func:`clear_frozen` (a replay makes none, nor
    does a recording that failed)."""
    return _MADE[0]


def _dropping_recordings_first(flush: Callable[[], None]) -> Callable[[], None]:
    """``dr.flush_kernel_cache``, made to drop diffenv's recordings before the kernels.

    Dr.Jit 1.5 replays a recording with the kernels copied into it when it was recorded
    (drjit-core ``src/record_ts.cpp``, ``Recording::replay_launch`` launches
    ``op.kernel.kernel``), and before a replay checks only that a kernel with the same key is
    in the cache again (``Recording::check_kernel_cache``). After a flush, as soon as the same
    kernel is compiled once more (another plan with the same kernels, the same render traced),
    a replay runs freed code: a segfault, heap corruption or a wrong image. Recordings are
    plain to re-make, so a flush simply drops them; the plans seen stay seen.
    """
    @functools.wraps(flush)
    def flush_kernel_cache() -> None:
        _release()
        flush()
    flush_kernel_cache.diffenv_unwrapped = flush
    return flush_kernel_cache


# Python callers look the function up when they call it (a conftest, a notebook); a flush
# from C++ or through a reference taken before ``import diffenv`` is not seen.
if not hasattr(dr.flush_kernel_cache, "diffenv_unwrapped"):
    dr.flush_kernel_cache = _dropping_recordings_first(dr.flush_kernel_cache)


def frozen_render(body: Callable[[object], object], state: tuple, seed: int,
                  freeze: bool = True):
    """``body(seed)``, replayed from a recording when ``state`` was rendered before.

    A render without gradients runs in :func:`~.conditional.skipping_inactive_lanes`;
    ``freeze=False`` (host assembly, progress bars) always traces.

    Args:
        body: the render, ``seed -> image``; it must read only what ``state`` holds (and
            constants), and take its seed from the argument.
        state: everything the body reads (scene, lighting, options), walked by
            :func:`fingerprint`.
        seed (int): the render's seed.

    Returns:
        what ``body`` returns (a tensor), bitwise the same as an unfrozen call.
    """
    arrays: list = []
    # plain_shading() changes the kernel a trace builds: it is part of the plan
    plan = (fingerprint(state, arrays), plain_shading_requested())
    if any(dr.grad_enabled(a) for a in arrays if dr.is_jit_v(a)):
        return body(seed)           # differentiated: traced, with plain masked shading
    with skipping_inactive_lanes():
        if not freeze:
            return body(seed)
        return _frozen_call(body, plan, arrays, seed)


def _frozen_call(body, plan: tuple, arrays: list, seed: int):
    """The first call of a plan traced, later ones replayed (module docstring)."""
    # the plan itself is the dictionary key (compared, not only hashed)
    seen = _SEEN.get(plan)
    if seen is None:
        seen = _SEEN[plan] = [0, False]
    seen[0] += 1
    _SEEN.move_to_end(plan)
    while len(_SEEN) > 4 * RECORDINGS:
        _release(_SEEN.popitem(last=False)[0])
    if seen[0] == 1 or seen[1]:
        return body(seed)
    frozen = _RECORDED.get(plan)
    if frozen is None:
        # Dr.Jit warns past warn_after recordings: a plan stops at RERECORDS before that
        frozen = _RECORDED[plan] = dr.freeze(_replay, limit=RERECORDS,
                                             warn_after=2 * RERECORDS)
        while len(_RECORDED) > RECORDINGS:
            _release(next(iter(_RECORDED)))
    _RECORDED.move_to_end(plan)
    before, image = frozen.n_recordings, None
    try:
        image = _recorded_call(frozen, body, arrays, seed)
    except RuntimeError as error:
        _keep_interrupt(error)      # else, e.g. an operation Dr.Jit cannot record: traced
    if image is not None:
        _MADE[0] += frozen.n_recordings - before
    if image is None or frozen.n_recordings >= RERECORDS:
        seen[1] = True              # traced from now on (module docstring)
        _release(plan)
    return body(seed) if image is None else image


def _recorded_call(frozen, body, arrays: list, seed: int):
    """``frozen(arrays, seed)`` with ``body`` in :data:`_CURRENT`, Python's cyclic garbage
    collector paused (what became garbage meanwhile is collected after it, as usual).

    A collection while Dr.Jit records may free an array imported from numpy without a copy
    (its release callback, ``ndarray_free_cb`` in Dr.Jit's Python bindings, enqueues a host
    function) or a Mitsuba scene on the CPU (its Embree or kd-tree release does the same,
    Mitsuba's ``scene_embree.inl``). A recording refuses that
    (``RecordThreadState::enqueue_host_func(): this function cannot be recorded!``) inside a
    callback that cannot raise, so the process aborts.
    """
    collecting = gc.isenabled()
    gc.disable()
    _CURRENT.body = body
    try:
        return frozen(arrays, dr.opaque(mi.UInt32, seed))
    finally:
        _CURRENT.body = None
        if collecting:
            gc.enable()


def _keep_interrupt(error: RuntimeError) -> None:
    """dr.freeze wraps what the body raised; a Ctrl-C must stay a KeyboardInterrupt."""
    cause = error.__cause__ or error.__context__
    while cause is not None:
        if isinstance(cause, KeyboardInterrupt):
            raise KeyboardInterrupt from None
        cause = cause.__cause__ or cause.__context__
