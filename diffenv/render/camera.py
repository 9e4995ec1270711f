"""Pixel samples and primary rays: which pixel and sample each lane is, and its camera ray.

A render is one wavefront of ``width · height · spp`` lanes, pixel-major: lane k belongs to
pixel p = k div spp (row-major, row 0 at the top) and is its sample s = k mod spp.

* Sub-pixel positions: the first spp points of the pixel's own Owen-scrambled Sobol
  sequence (:mod:`diffenv.sampling.qmc`, pair 0; Burley 2020), a (0, m, 2)-net when spp = 2^m
  and stratified in every k×k grid then, at any spp a low-discrepancy prefix; each pixel's
  scramble comes from (pixel, seed). ``jitter=False`` puts the samples at the centres of fixed
  strata instead (deterministic rays, for tests): the cells of a k×k grid when spp = k²,
  otherwise the additive recurrence R2 (Roberts 2018, the 2-D golden-ratio sequence,
  α = (1/g, 1/g²), g³ = g + 1); spp = 1: the pixel centre.
* A render is deterministic for a seed, and the seed is an opaque kernel input: changing it
  does not recompile the kernel. :func:`tea_uniform_pair` (TEA hashes of (key, seed), Zafar
  et al. 2010, Mitsuba's ``sample_tea_32``) gives independent streams to code that needs them.
* Rays: Mitsuba's ``perspective`` sensor (mitsuba3@v3.9.1:src/sensors/perspective.cpp and
  ``perspective_projection`` in include/mitsuba/render/sensor.h). A film position
  (s_x, s_y) ∈ [0, 1]² maps to the camera-space point (X·tan(fov/2), Y·tan(fov/2), 1) with
  X = 1 − 2 s_x (camera +x is image *left*, as ``look_at`` builds it) and Y = (1 − 2 s_y)·H/W;
  the ray starts on the near clip plane and ends on the far one, exactly as
  ``sensor.sample_ray`` does (tests/test_render.py compares the two ray by ray).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi

from .. import _checks
from ..sampling import qmc
from ..scene import FAR_CLIP, NEAR_CLIP, Camera

__all__ = ["Lanes", "pixel_lanes", "sample_offsets", "camera_rays", "film_rays", "primary_rays",
           "tea_uniform_pair", "R2_ALPHA"]

#: R2 sequence constants: 1/g and 1/g², g the plastic number (g³ = g + 1).
_PLASTIC = 1.32471795724474602596
R2_ALPHA = (1.0 / _PLASTIC, 1.0 / (_PLASTIC * _PLASTIC))


@dataclass(frozen=True)
class Lanes:
    """Which pixel and which of its samples every lane of a render's wavefront is.

    Attributes:
        pixel (mi.UInt32): pixel index (row-major) of each lane.
        sample (mi.UInt32): sample index in ``[0, spp)`` of each lane within its pixel.
        width (int), height (int): the film resolution.
        spp (int): samples per pixel.
        seed (int): the render's seed; estimators that draw their own random numbers derive
            their streams from it (see :func:`tea_uniform_pair`).
        key (mi.UInt32 | None): what seeds each lane's sequences (None: its pixel); a
            pixel's extra samples (:mod:`.edges`) have keys of their own, so that their
            sequences are independent of its first spp.
    """

    pixel: mi.UInt32
    sample: mi.UInt32
    width: int
    height: int
    spp: int
    seed: int
    key: mi.UInt32 | None = None

    @property
    def sequence_key(self) -> mi.UInt32:
        """The key of the lanes' random sequences (:attr:`key`, else :attr:`pixel`)."""
        return self.pixel if self.key is None else self.key


def pixel_lanes(camera: Camera, spp: int, seed: int) -> Lanes:
    """The :class:`Lanes` of a ``camera.width × camera.height`` film at ``spp`` samples."""
    width, height = int(camera.width), int(camera.height)
    lane = dr.arange(mi.UInt32, width * height * spp)
    pixel = lane // spp
    return Lanes(pixel, lane - pixel * spp, width, height, spp, seed)


def tea_uniform_pair(key: mi.UInt32, seed: mi.UInt32) -> tuple[mi.Float, mi.Float]:
    """Two uniform floats in [0, 1) from one 4-round TEA encryption of (key, seed).

    Both 32-bit halves of the cipher output are used, half the cost of two
    ``sample_tea_float32`` calls; each keeps its top 23 bits as the mantissa of a float in
    [1, 2) (as ``sample_tea_float32`` does), minus 1.
    """
    first, second = mi.sample_tea_32(key, seed)

    def unit(bits):
        return dr.reinterpret_array(mi.Float, (bits >> 9) | 0x3F800000) - 1.0
    return unit(first), unit(second)


def sample_offsets(pixel: mi.UInt32, sample: mi.UInt32, spp: int, seed: int,
                   jitter: bool = True) -> tuple[mi.Float, mi.Float]:
    """Sub-pixel offsets in [0, 1)² of sample ``sample`` (< spp) of pixel ``pixel``.

    The pixel's scrambled Sobol points, or with ``jitter=False`` the centres of fixed strata
    (module docstring). ``seed`` is an opaque kernel input.
    """
    if jitter:
        return qmc.PixelSequence(pixel, sample, spp, seed).offset()
    root = math.isqrt(spp)
    if root * root == spp:
        row = sample // root
        col = sample - row * root
        return (mi.Float(col) + 0.5) * (1.0 / root), (mi.Float(row) + 0.5) * (1.0 / root)
    # frac(sample · α) in 32-bit fixed point (the product wraps modulo 2³²): exact for any
    # sample index, where float32 sample · α keeps no fractional bits beyond index 2²⁴.
    x = 0.5 + _fixed_point_fraction(sample, R2_ALPHA[0])
    y = 0.5 + _fixed_point_fraction(sample, R2_ALPHA[1])
    return x - dr.floor(x), y - dr.floor(y)


def _fixed_point_fraction(index: mi.UInt32, alpha: float) -> mi.Float:
    """frac(index · alpha) for alpha in (0, 1), from the top 24 bits of index · ⌊alpha · 2³²⌉."""
    product = index * mi.UInt32(int(round(alpha * 2.0 ** 32)))
    return mi.Float(product >> 8) * (1.0 / (1 << 24))


def camera_rays(camera: Camera, lanes: Lanes, jitter: bool = True) -> mi.Ray3f:
    """The camera ray of every lane, through film position ``(pixel + offset) / resolution``."""
    width, height = lanes.width, lanes.height
    row = lanes.pixel // width
    col = lanes.pixel - row * width
    dx, dy = sample_offsets(lanes.sequence_key, lanes.sample, lanes.spp, lanes.seed, jitter)
    film_x = (mi.Float(col) + dx) * (1.0 / width)
    film_y = (mi.Float(row) + dy) * (1.0 / height)
    return film_rays(camera, width, height, film_x, film_y)


def film_rays(camera: Camera, width: int, height: int, film_x: mi.Float, film_y: mi.Float
              ) -> mi.Ray3f:
    """The rays through film positions (film_x, film_y) ∈ [0, 1]² of a ``width × height``
    film (module docstring: Mitsuba's ``perspective`` sensor)."""
    tan_half = math.tan(math.radians(float(camera.fov)) * 0.5)
    aspect = width / height
    local = mi.Vector3f((1.0 - 2.0 * film_x) * tan_half,
                        (1.0 - 2.0 * film_y) * (tan_half / aspect), 1.0)
    inv_norm = dr.rsqrt(dr.squared_norm(local))
    to_world = mi.Transform4f(camera.to_world())
    direction = to_world @ mi.Vector3f(local * inv_norm)
    # sample_ray: near_t = near_clip / d_local.z, and the ray ends on the far clip plane.
    inv_z = dr.rcp(local.z * inv_norm)
    origin = to_world @ mi.Point3f(0, 0, 0)
    ray = mi.Ray3f(mi.Point3f(origin + direction * (NEAR_CLIP * inv_z)), direction)
    ray.maxt = (FAR_CLIP - NEAR_CLIP) * inv_z
    return ray


def primary_rays(camera: Camera, spp: int = 1, seed: int = 0, jitter: bool = True) -> mi.Ray3f:
    """Camera rays of all ``width · height · spp`` lanes (pixel-major, then sample).

    Exactly the rays of Mitsuba's ``perspective`` sensor (:meth:`Camera.sensor_dict`) for the
    film positions ``(pixel + offset) / resolution`` (module docstring).

    Raises:
        ValueError: ``spp`` not an integer >= 1 or ``seed`` not an integer in [0, 2**31).
    """
    spp = _checks.count("primary_rays()", "spp", spp)
    seed = _checks.seed("primary_rays()", seed)
    return camera_rays(camera, pixel_lanes(camera, spp, seed), jitter)
