"""Pixels whose footprint mixes very different radiances take more camera samples: unbiased,
decided before any sample is drawn.

Where a pixel's footprint spans two surfaces, or a surface and the environment behind it,
its value is an area-weighted mix of very different radiances, and a camera sample lands on
one or the other: at 1–16 spp this *footprint* variance was half the error of the sky-lit
orange at 128². The other half was at its terminator: there the bump map's dimples, smaller
than a pixel, turn toward the sun and away from it within one footprint, so a camera sample
lands on a sunlit facet or a dark one (the pixels within 0.1 of n·s = 0 were 3 % of the
image and half its relMSE at 1 spp, *development*). A deterministic pre-pass finds both
kinds — rays through a ``LATTICE`` × ``LATTICE`` grid of film points per pixel, corners
included —

* a *silhouette pixel*: the objects (or the background) its points hit are not all the same;
* a *light-boundary pixel* (:func:`light_boundary_direction`: only with a bump-mapped object
  that integrates the light, under an environment whose bright set fills a small cap): its
  points on such objects disagree on whether the bright set's axis s lights them, by the
  rules of the unbiased estimator's shading (``sampled.bump_visibility``): s on the
  viewer-facing side of the bumped normal, on the same side of the bumped and the
  unperturbed normal, and above the geometric tangent plane of a closed convex object;

and the render gives each of them ``edges`` more sets of spp samples, a second launch of the
film's kernel (:class:`diffenv.render.passes.ExtraSamples`), the pixel's value the mean of
all its ``(1 + edges) · spp`` samples.

The choice of pixels depends on the geometry, the camera and the environment's bright set
only, never on a sample drawn, so every pixel's estimate stays an unbiased mean of samples of
its footprint (adaptive sampling that reads the samples' values is biased, Kirk & Arvo 1991,
"Unbiased sampling techniques for image synthesis", SIGGRAPH; this is a partition fixed
beforehand). Any such rule is unbiased; these two are where the measured variance was.
A feature thinner than the lattice's spacing can go unnoticed: its pixels keep spp samples,
unbiased, only noisier. Each extra set is a scrambled sequence of its own (keyed by its
virtual pixel), independent of the pixel's first spp, which are bitwise the samples it takes
without them. Smooth objects have no light-boundary pixels (their cosine falls to zero
continuously at the terminator), and conductors without a bump map gained nothing from them
(the α = 0.2 and 0.5 spheres: relMSE −9 … −15 % for as much more time, *development*).

The pre-pass costs one host read-back per (scene geometry, camera, bright set):
:func:`extra_samples` caches its result under the render's description of the scene.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import drjit as dr
import mitsuba as mi
import numpy as np

from .. import _checks
from ..sampling.bright import BrightSampler
from ..scene_parts import lit_by_environment
from .camera import film_rays
from .intersect import trace
from .passes import ExtraSamples
from .sampled import NARROW_ALPHA, bump_visibility
from .shade import Surface

__all__ = ["EDGE_SAMPLES", "LATTICE", "LIGHT_CAP_DEGREES", "silhouette_pixels",
           "sampled_pixels", "light_boundary_direction", "extra_samples", "edge_samples_for",
           "material_edge_samples"]

#: Extra sets of spp camera samples of a silhouette pixel (:func:`material_edge_samples`,
#: the default of ``render(edges=None)`` with the unbiased estimator). Of 0, 2, 4, 8 on the
#: sky-lit orange and the α = 0.2 sphere at 128², 1–16 spp, 4 gave the lowest relMSE ×
#: time^1.35 (the path tracer's slope) or one within the timings' noise of it; the
#: prefiltered preview keeps its images (0).
EDGE_SAMPLES = 4
#: Widest cap (half-angle, degrees) of a bright set whose axis stands for it in the
#: light-boundary test (:func:`light_boundary_direction`): a sun of up to a few degrees and
#: the blur of its texels.
LIGHT_CAP_DEGREES = 10.0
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
    return sampled_pixels(scene, camera, closed_form, None, lattice)


def sampled_pixels(scene, camera, closed_form: bool, light=None,
                   lattice: int = LATTICE) -> np.ndarray:
    """Row-major indices (int64, ascending) of ``camera``'s silhouette pixels and, with
    ``light`` (a unit world direction, :func:`light_boundary_direction`; None: none), its
    light-boundary pixels (module docstring)."""
    lattice = _checks.count("sampled_pixels()", "lattice", lattice)
    width, height = int(camera.width), int(camera.height)
    if not scene.objects:
        return np.zeros(0, np.int64)
    columns = width * lattice + 1
    band = max(1, _PROBE_LANES // (columns * lattice))       # pixel rows per kernel
    found = []
    for first in range(0, height, band):
        rows = min(band, height - first)
        probes = _probe_states(scene, camera, closed_form, lattice, first, rows, columns,
                               light)
        points = probes.reshape(rows * lattice + 1, columns)
        windows = np.lib.stride_tricks.sliding_window_view(
            points, (lattice + 1, lattice + 1))[::lattice, ::lattice]
        mixed = windows.min(axis=(2, 3)) != windows.max(axis=(2, 3))
        found.append(np.flatnonzero(mixed.ravel()) + first * width)
    return np.concatenate(found)


def _probe_states(scene, camera, closed_form: bool, lattice: int, first_row: int, rows: int,
                  columns: int, light) -> np.ndarray:
    """Per probe point of pixel rows ``[first_row, first_row + rows)`` (their lattice rows,
    both borders included): 2 × (the object index + 1, 0: nothing), plus 1 where ``light``
    lights a light-boundary object there. Two points differ exactly where they hit different
    objects or disagree on the light."""
    width, height = int(camera.width), int(camera.height)
    point = dr.arange(mi.UInt32, (rows * lattice + 1) * columns)
    row = point // columns
    col = point - row * columns
    film_x = mi.Float(col) * (1.0 / (width * lattice))
    film_y = (mi.Float(row) + first_row * lattice) * (1.0 / (height * lattice))
    ray = film_rays(camera, width, height, film_x, film_y)
    hits = trace(scene, ray, closed_form)
    lit = None
    if light is not None and any(_has_light_boundary(o) for o in scene.objects):
        lit = _lit(scene, ray, hits, mi.Vector3f(*(float(c) for c in light)))
    states = mi.UInt32(0)
    for index, (obj, mask) in enumerate(zip(scene.objects, hits.masks)):
        state = mi.UInt32(2 * (index + 1))
        if lit is not None and _has_light_boundary(obj):
            state = dr.select(lit, state + 1, state)
        states = dr.select(mask, state, states)
    return np.asarray(states + dr.zeros(mi.UInt32, dr.width(point)))


def _has_light_boundary(obj) -> bool:
    """Whether an object's light-boundary pixels are sampled more: bump-mapped, with a
    material that integrates the environment's light over a lobe (module docstring)."""
    return obj.bump is not None and (obj.material.kind == "rough_mirror"
                                     or lit_by_environment(obj.material))


def _lit(scene, ray: mi.Ray3f, hits, light: mi.Vector3f) -> mi.Bool:
    """Whether ``light`` reaches the probe points by the unbiased shading's own rules: the
    viewer-facing bumped normal's side (:meth:`.shade.Surface.toward_viewer`) and
    :func:`.sampled.bump_visibility` (module docstring)."""
    surface = Surface.at(scene, None, ray, hits, None, None)      # the bumped normals
    lit = dr.dot(surface.toward_viewer(), light) > 0
    visible = bump_visibility(surface, surface.group(lambda material: True))
    return lit if visible is None else lit & visible(light)


def light_boundary_direction(scene, lighting) -> tuple | None:
    """The world direction whose light boundary :func:`sampled_pixels` follows: the bright
    set's axis (:class:`~diffenv.sampling.bright.BrightSampler`) where the unbiased
    estimator's ``lighting`` has one within a cap of :data:`LIGHT_CAP_DEGREES` and the scene
    has an object with a light boundary; else None. (A wider bright set lights with soft
    boundaries, or from several directions, which one axis does not describe.)"""
    if lighting is None or not any(_has_light_boundary(o) for o in scene.objects):
        return None
    for light in getattr(lighting, "lights", ()):
        if (isinstance(light, BrightSampler) and light.world_axis is not None
                and light.cap_angle <= math.radians(LIGHT_CAP_DEGREES)):
            return tuple(float(c) for c in light.world_axis)
    return None


def extra_samples(key: tuple, scene, camera, closed_form: bool, sets: int,
                  light=None) -> ExtraSamples:
    """The :class:`~.passes.ExtraSamples` of ``camera``'s silhouette and light-boundary
    pixels (:func:`sampled_pixels`, ``light`` as there) at ``sets`` extra sets of spp samples
    each, cached under ``key`` (the render's description of the scene, the camera index, the
    intersector) and the light."""
    full = key + (sets, light)
    tables = _CACHE.get(full)
    if tables is None:
        found = sampled_pixels(scene, camera, closed_form, light)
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
