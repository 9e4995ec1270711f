"""Silhouette pixels take more camera samples: unbiased, decided before any sample is drawn.

Where a pixel's footprint spans two surfaces, or a surface and the environment behind it,
its value is an area-weighted mix of very different radiances, and a camera sample lands on
one or the other: at 1–16 spp this *footprint* variance was half the error of the sky-lit
orange at 128² (the rest: the lighting and the bump detail inside the disc). A
deterministic pre-pass finds those pixels — rays through a ``LATTICE`` × ``LATTICE`` grid of
film points per pixel, corners included, and a pixel is a *silhouette pixel* where the
objects (or the background) its points hit are not all the same — and the render gives each
of them ``edges`` more sets of spp samples, a second launch of the film's kernel
(:class:`diffenv.render.passes.ExtraSamples`), the pixel's value the mean of all its
``(1 + edges) · spp`` samples.

The choice of pixels depends on the geometry and the camera only, never on a sample drawn,
so every pixel's estimate stays an unbiased mean of samples of its footprint (adaptive
sampling that reads the samples' values is biased, Kirk & Arvo 1991, "Unbiased sampling
techniques for image synthesis", SIGGRAPH; this is a partition fixed beforehand).
A feature thinner than the lattice's spacing can go unnoticed: its pixels keep spp samples,
unbiased, only noisier. Each extra set is a scrambled sequence of its own (keyed by its
virtual pixel), independent of the pixel's first spp, which are bitwise the samples it takes
without them.

The pre-pass costs one host read-back per (scene geometry, camera): :func:`extra_samples`
caches its result under the render's description of the scene.
"""

from __future__ import annotations

from collections import OrderedDict

import drjit as dr
import mitsuba as mi
import numpy as np

from .. import _checks
from .camera import film_rays
from .intersect import trace
from .passes import ExtraSamples
from .sampled import NARROW_ALPHA

__all__ = ["EDGE_SAMPLES", "LATTICE", "silhouette_pixels", "extra_samples",
           "edge_samples_for", "material_edge_samples"]

#: Extra sets of spp camera samples of a silhouette pixel (:func:`material_edge_samples`,
#: the default of ``render(edges=None)`` with the unbiased estimator). Of 0, 2, 4, 8 on the
#: sky-lit orange and the α = 0.2 sphere at 128², 1–16 spp, 4 gave the lowest relMSE ×
#: time^1.35 (the path tracer's slope) or one within the timings' noise of it; the
#: prefiltered preview keeps its images (0).
EDGE_SAMPLES = 4
#: Probe points per pixel side (a (LATTICE + 1)² grid per pixel, shared with its neighbours).
LATTICE = 4
#: Probe rays per pre-pass kernel (bands of pixel rows beyond it), for large films.
_PROBE_LANES = 1 << 22
#: Extra-sample tables of the scenes rendered last: (scene description, camera, ...) -> them.
_CACHE: "OrderedDict[tuple, ExtraSamples]" = OrderedDict()
_CACHE_SIZE = 32


def silhouette_pixels(scene, camera, closed_form: bool, lattice: int = LATTICE) -> np.ndarray:
    """Row-major indices (int64, ascending) of the pixels of ``camera``'s film whose
    probe points (module docstring) hit different objects, or an object and nothing."""
    lattice = _checks.count("silhouette_pixels()", "lattice", lattice)
    width, height = int(camera.width), int(camera.height)
    if not scene.objects:
        return np.zeros(0, np.int64)
    columns = width * lattice + 1
    band = max(1, _PROBE_LANES // (columns * lattice))       # pixel rows per kernel
    found = []
    for first in range(0, height, band):
        rows = min(band, height - first)
        ids = _object_ids(scene, camera, closed_form, lattice, first, rows, columns)
        points = ids.reshape(rows * lattice + 1, columns)
        windows = np.lib.stride_tricks.sliding_window_view(
            points, (lattice + 1, lattice + 1))[::lattice, ::lattice]
        mixed = windows.min(axis=(2, 3)) != windows.max(axis=(2, 3))
        found.append(np.flatnonzero(mixed.ravel()) + first * width)
    return np.concatenate(found)


def _object_ids(scene, camera, closed_form: bool, lattice: int, first_row: int, rows: int,
                columns: int) -> np.ndarray:
    """Object index + 1 (0: nothing) hit by each probe point of pixel rows
    ``[first_row, first_row + rows)`` (their lattice rows, both borders included)."""
    width, height = int(camera.width), int(camera.height)
    point = dr.arange(mi.UInt32, (rows * lattice + 1) * columns)
    row = point // columns
    col = point - row * columns
    film_x = mi.Float(col) * (1.0 / (width * lattice))
    film_y = (mi.Float(row) + first_row * lattice) * (1.0 / (height * lattice))
    hits = trace(scene, film_rays(camera, width, height, film_x, film_y), closed_form)
    ids = mi.UInt32(0)
    for index, mask in enumerate(hits.masks):
        ids = dr.select(mask, index + 1, ids)
    return np.asarray(ids + dr.zeros(mi.UInt32, dr.width(point)))


def extra_samples(key: tuple, scene, camera, closed_form: bool, sets: int) -> ExtraSamples:
    """The :class:`~.passes.ExtraSamples` of ``camera``'s silhouette pixels
    (:func:`silhouette_pixels`) at ``sets`` extra sets of spp samples each, cached under
    ``key`` (the render's description of the scene, the camera index, the intersector)."""
    full = key + (sets,)
    tables = _CACHE.get(full)
    if tables is None:
        found = silhouette_pixels(scene, camera, closed_form)
        tables = _CACHE[full] = ExtraSamples(found, int(camera.width) * int(camera.height),
                                             sets)
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    _CACHE.move_to_end(full)
    return tables


def edge_samples_for(edges: int | None, estimator: str, jitter: bool, scene,
                     bright: bool = False) -> int:
    """Extra sets of spp samples of silhouette pixels: ``edges`` when given (an integer ≥ 0),
    else 0 for the prefiltered preview, ``jitter=False``'s deterministic rays and a scene
    with neither environment nor lights (black: nothing to resolve), and otherwise the
    largest of its objects' :func:`material_edge_samples` (``bright``: the environment has a
    bright set, :class:`~diffenv.sampling.bright.BrightSampler`)."""
    if edges is not None:
        return _checks.integer("render()", "edges", edges, 0)
    if estimator != "unbiased" or not jitter or (scene.environment is None
                                                 and not scene.lights):
        return 0
    return max((material_edge_samples(o.material, bright) for o in scene.objects), default=0)


def material_edge_samples(material, bright: bool = False) -> int:
    """:data:`EDGE_SAMPLES` where a silhouette holds much of the error, else 0.

    * diffuse and Phong surfaces: their rim's shading differs from what lies behind it
      (the sky-lit orange at 128²: relMSE −37 … −14 % without a sun, −40 … −45 % with one,
      at 1–64 spp, for ~20 % more time);
    * rough conductors of α ≥ ``sampled.NARROW_ALPHA`` under an environment with a bright
      set: the rim catches the sun at grazing angles (α = 0.2 and 0.5: −26 … −58 %); without
      one the rim mirrors the sky beside the object (−1 … −6 %, not worth the time);
    * mirrors, glass and narrow lobes: their rim mirrors what lies beside it (a tenth of the
      α = 0.05 sphere's error is its silhouette).

    Measured with experiments/estimators.py (the study with and without the sun)."""
    if material.kind in ("diffuse", "phong"):
        return EDGE_SAMPLES
    if (material.kind == "rough_mirror" and float(material.alpha) >= NARROW_ALPHA
            and bright):
        return EDGE_SAMPLES
    return 0
