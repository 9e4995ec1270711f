"""The differentiable forward model: ``render(scene) -> mi.TensorXf[H, W, 3]`` (linear radiance).

One wavefront of ``width · height · spp`` lanes: primary rays from the camera, visibility,
diffenv's shading, then one block reduction over each pixel's ``spp`` consecutive lanes (a box
filter). Visibility is closed form for analytic shapes (spheres with a similarity transform,
rectangles with a positive-determinant transform) and Mitsuba's ``ray_intersect`` otherwise
(meshes, cubes, disks, cylinders, or ``intersector="mitsuba"``); see "Intersection" below.

Conventions
-----------
* Camera: Mitsuba's ``perspective`` sensor (mitsuba3@v3.9.1:src/sensors/perspective.cpp and
  ``perspective_projection`` in include/mitsuba/render/sensor.h). A film position
  (s_x, s_y) ∈ [0, 1]² (row 0 at the top) maps to the camera-space point
  (X·tan(fov/2), Y·tan(fov/2), 1) with X = 1 − 2 s_x (camera +x is image *left*, as ``look_at``
  builds it) and Y = (1 − 2 s_y)·H/W; the ray starts at the near clip plane, exactly as
  ``sensor.sample_ray`` does (tests/test_render.py compares the two ray by ray).
* Pixel samples: lane k of pixel p is sample s = k mod spp. When spp is a square k², sample s
  is jittered inside cell (s mod k, s div k) of a k×k grid (stratified sampling); otherwise the
  additive recurrence R2 (Roberts 2018, the 2-D golden-ratio sequence, α = (1/g, 1/g²),
  g³ = g + 1) with a random Cranley–Patterson shift per pixel. Random numbers are TEA hashes of
  (lane, seed) (``mi.sample_tea_32``: one encryption gives both coordinates), so a render is
  deterministic for a seed and the
  seed is an opaque kernel input (changing it does not recompile). ``jitter=False`` puts each
  sample at the centre of its stratum (spp = 1: the pixel centre).
* Shading normal: ``si.sh_frame.n``, or ``obj.bump.normal(si)`` for an object with a bump map.
* mirror: r = d − 2 (d·n) n (d: the propagation direction), then the environment in r.
* glass, the *refraction map* of the seed: one interface only (the refracted ray looks the
  environment up directly, it never leaves the object through a second surface), Snell's law
  with relative index ior (entering) or 1/ior (leaving, when the ray hits a back face), total
  internal reflection, and the exact unpolarised dielectric Fresnel reflectance F mixing
  F·L(r) + (1 − F)·L(t) (see :mod:`diffenv.shading.optics`).
* rough_mirror (issue 7): a GGX conductor (Mitsuba's ``roughconductor``, ``distribution =
  "ggx"``, Smith's separable G) under the environment, by the **split-sum approximation**
  (Karis 2013; :mod:`diffenv.shading.envlight`): L = L_α(r)·color·(A + B)(n·v, α), with L_α the
  GGX-prefiltered environment (:class:`~diffenv.maps.prefilter.PrefilteredCubeMap`) in the
  mirror direction r and A + B the single-scattering directional albedo (the DFG table at
  F₀ = 1). The Fresnel term is the *constant* F = color (Mitsuba's ``material = "none"``
  conductor with ``specular_reflectance = color``), not Schlick's: that is the model Mitsuba
  evaluates exactly, and for a white conductor (color = 1) the two coincide. One-sided (black
  where n·v ≤ 0), like Mitsuba's conductors. Its bias is documented in envlight.py (lobe
  shape at grazing view, product of integrals, prefilter weights); tests/test_glossy.py and
  experiments/prefiltered.py measure it against Mitsuba.
* diffuse with ``lit_by = "environment"`` or ``"both"`` (issue 7): albedo/π · E(n), E the
  order-2 spherical-harmonic irradiance of the environment (Ramamoorthi & Hanrahan 2001,
  :func:`~diffenv.maps.prefilter.irradiance_sh`) at the (bumped, viewer-facing) shading
  normal; no self-occlusion (exact for a convex object under a distant environment, up to
  the order-2 truncation). ``"both"`` adds the lights' contribution below.
* diffuse (``lit_by = "lights"``, the default, and ``"both"``) / phong: a local model, no
  shadows, lit by the scene's lights. Two-sided: the normal is turned toward the viewer. With l the unit
  direction to the light and E the irradiance it delivers at normal incidence (point: I/r²,
  directional: the given irradiance), the BRDF is Lambert plus the *normalised modified Phong*
  lobe (Lafortune & Willems 1994; Mitsuba 0.6's ``phong`` plugin):

      f = color/π + specular·(e + 2)/(2π)·max(0, r_l·v)^e,   r_l = 2 (n·l) n − l,  v = −d,
      L = Σ_lights f · E · max(0, n·l).

* Misses see the environment in the ray direction. Every environment lookup is multiplied by
  ``scene.environment_scale``; ``scene.environment = None`` is black.

Prefiltered lighting (rough_mirror, environment-lit diffuse)
-----------------------------------------------------------
Built from ``scene.environment`` once per render call, only when the scene needs it:
the GGX chain only with rough mirrors, with one level at each distinct α of the scene (so the
lookup reads its level, blending in a neighbour only through float32 rounding of √α — a
weight of ~1e-7), and the 9 SH coefficients
only with environment-lit diffuse objects. A :class:`~diffenv.maps.CubeMap` is prefiltered
as is; any other map is first resampled to a cube of :data:`PREFILTER_CUBE_RESOLUTION` faces
(differentiably). Everything is differentiable: gradients reach the base environment texels
through the resampling, the prefilter quadrature (a custom op with its transposed sum) and the
SH projection. When the environment's data tensor is **not** grad-enabled the result is cached
(:func:`environment_lighting`): the key is the identity of the map object and of its data
tensor *and* the tensor's Dr.Jit variable index (an in-place write such as ``data += 1`` or a
scatter gives the same Python object a new index, so it is seen), plus the map's frame and
filter, the α set, the cube resolution and the Mitsuba variant; the entry keeps a reference to
the tensor, so its ``id`` cannot be reused while cached. Repeated renders (``compare``'s warm
calls, animation frames) therefore do not re-prefilter; a grad-enabled tensor (a fit) is
prefiltered on every call, as its gradients require.

Intersection
------------
``intersector="auto"`` (default) intersects in closed form when *every* object is analytic and
falls back to Mitsuba's ``ray_intersect`` otherwise; ``"mitsuba"`` always uses Mitsuba. The
closed forms reproduce the surface interaction Mitsuba 3.9 computes for the same shape
(tests/test_render.py compares the two paths image by image):

* sphere (mitsuba3@v3.9.1:src/shapes/sphere.cpp, ``ray_intersect_preliminary_impl`` and the
  differentiable branch of ``compute_surface_interaction``): centre c = to_world·0, radius
  r = |to_world·x̂|; the quadratic is solved from the foot of the perpendicular from c onto
  the ray (Mitsuba's robustness trick), p = o + t·d, n = normalize(p − c), local = to_object·p,
  uv = (φ/2π, θ/π), dp_du = to_world·(−y, x, 0)·2π, dp_dv = to_world·(z cos φ, z sin φ, −r_d)·π
  with (1, 0, 0) where r_d = 0 (the poles).
* rectangle (a two-triangle mesh in Mitsuba 3.9, vertices (±1, ±1, 0), uv = ((x+1)/2, (y+1)/2),
  vertex normals +z): the ray is moved to object space and meets z = 0; n = normalize(to_world⁻ᵀ ẑ),
  dp_du = to_world·(2, 0, 0), dp_dv = to_world·(0, 2, 0) (render/mesh.cpp's formula, exact
  for this parametrisation).

Neither builds a Mitsuba scene, so a scene of analytic shapes never pays for one (nor for
Embree's BVH or the ray-tracing call inside the kernel).

Leave out what a scene does not need
------------------------------------
Shading code is generated from the scene's contents with plain Python conditions on the scene
(not on lane data): no bump code without a bump map, no refraction without glass, no light loop
without lights and light-lit diffuse/phong objects, no prefilter (nor its kernels) without
rough mirrors, no SH code without environment-lit diffuse objects, no object dispatch with a
single object, and no environment lookup without an environment. Nothing is ``dr.detach``-ed and nothing is
grad-enabled here: gradients flow to whatever map tensors the caller grad-enabled
(environment texels, height texels), and to nothing else. tests/test_kernels.py checks this on
Dr.Jit's kernel history.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import drjit as dr
import mitsuba as mi
import numpy as np

from .maps.base import apply_rotation
from .shading.envlight import EnvironmentLight
from .scene import (FAR_CLIP, MATERIALS, NEAR_CLIP, Camera, Scene, SceneError,
                    lit_by_environment, lit_by_lights)

__all__ = ["render", "primary_rays", "sample_offsets", "light_rotation", "analytic_shape",
           "environment_lighting", "EnvironmentLighting", "clear_lighting_cache",
           "INTERSECTORS", "PREFILTER_CUBE_RESOLUTION"]

#: Values of ``render(intersector=...)``.
INTERSECTORS = ("auto", "mitsuba", "analytic")
#: Relative tolerance on a sphere transform's column norms and orthogonality: beyond it the
#: transform is not a similarity and the sphere goes through Mitsuba (which assumes one).
_SIMILARITY_RTOL = 1e-6

#: Face resolution of the cube map a non-cube environment is resampled to before the GGX
#: prefilter: 64² faces (1.4° texels at a face centre) resolve lobes down to α ≈ 0.03 with
#: the prefilter's ≥ 4 source texels per α (maps/prefilter.py), and keep the α = 0.05 level's
#: quadrature (6·64² × 6·64² texel pairs) near a second on two CPU cores. Give the scene a
#: CubeMap to choose another resolution.
PREFILTER_CUBE_RESOLUTION = 64
#: Environments whose prefiltered lighting is kept (least recently used dropped first).
LIGHTING_CACHE_SIZE = 4

#: R2 sequence constants: 1/g and 1/g², g the plastic number (g³ = g + 1).
_PLASTIC = 1.32471795724474602596
R2_ALPHA = (1.0 / _PLASTIC, 1.0 / (_PLASTIC * _PLASTIC))


# ------------------------------------------------------------------------------------------
#  Pixel samples and primary rays
# ------------------------------------------------------------------------------------------

def _check_spp(owner: str, spp) -> int:
    if isinstance(spp, bool) or not isinstance(spp, int) or spp < 1:
        raise ValueError(f"{owner}: spp must be an integer >= 1, got {spp!r}")
    return spp


def _check_seed(owner: str, seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2 ** 31:
        raise ValueError(f"{owner}: seed must be an integer in [0, 2**31), got {seed!r}")
    return seed


def _uniform_pair(key: mi.UInt32, seed: mi.UInt32) -> tuple[mi.Float, mi.Float]:
    """Two uniform floats in [0, 1) from one 4-round TEA encryption of (key, seed) (Zafar et
    al. 2010, Mitsuba's ``sample_tea_32``): both 32-bit halves of the cipher output are used,
    half the cost of two ``sample_tea_float32`` calls. Each half keeps its top 23 bits as the
    mantissa of a float in [1, 2) (as ``sample_tea_float32`` does), minus 1."""
    first, second = mi.sample_tea_32(key, seed)

    def unit(bits):
        return dr.reinterpret_array(mi.Float, (bits >> 9) | 0x3F800000) - 1.0
    return unit(first), unit(second)


def sample_offsets(pixel: mi.UInt32, sample: mi.UInt32, spp: int, seed: int,
                   jitter: bool = True) -> tuple[mi.Float, mi.Float]:
    """Sub-pixel offsets in [0, 1)² of sample ``sample`` (< spp) of pixel ``pixel``.

    Stratified: a jittered k×k grid when spp = k², else the R2 sequence with a per-pixel random
    shift (module docstring). ``seed`` is an opaque kernel input.
    """
    seed_value = dr.opaque(mi.UInt32, seed)
    root = math.isqrt(spp)
    if root * root == spp:
        row = sample // root
        col = sample - row * root
        if jitter:
            u, v = _uniform_pair(pixel * spp + sample, seed_value)
        else:
            u = v = mi.Float(0.5)
        return (mi.Float(col) + u) * (1.0 / root), (mi.Float(row) + v) * (1.0 / root)
    index = mi.Float(sample)
    if jitter:
        shift_x, shift_y = _uniform_pair(pixel, seed_value)
    else:
        shift_x = shift_y = mi.Float(0.0)
    x = 0.5 + index * R2_ALPHA[0] + shift_x
    y = 0.5 + index * R2_ALPHA[1] + shift_y
    return x - dr.floor(x), y - dr.floor(y)


def primary_rays(camera: Camera, spp: int = 1, seed: int = 0, jitter: bool = True) -> mi.Ray3f:
    """Camera rays of all ``width · height · spp`` lanes (pixel-major, then sample).

    Exactly the rays of Mitsuba's ``perspective`` sensor (:meth:`Camera.sensor_dict`) for the
    film positions ``(pixel + offset) / resolution`` (module docstring).
    """
    spp = _check_spp("primary_rays()", spp)
    seed = _check_seed("primary_rays()", seed)
    width, height = int(camera.width), int(camera.height)
    lane = dr.arange(mi.UInt32, width * height * spp)
    pixel = lane // spp
    sample = lane - pixel * spp
    row = pixel // width
    col = pixel - row * width
    dx, dy = sample_offsets(pixel, sample, spp, seed, jitter)
    film_x = (mi.Float(col) + dx) * (1.0 / width)
    film_y = (mi.Float(row) + dy) * (1.0 / height)

    tan_half = math.tan(math.radians(float(camera.fov)) * 0.5)
    aspect = width / height
    local = mi.Vector3f((1.0 - 2.0 * film_x) * tan_half,
                        (1.0 - 2.0 * film_y) * (tan_half / aspect), 1.0)
    inv_norm = dr.rsqrt(dr.squared_norm(local))
    to_world = mi.Transform4f(camera.to_world())
    direction = to_world @ mi.Vector3f(local * inv_norm)
    # sample_ray: the ray starts on the near clip plane (near_t = near_clip / d_local.z) and
    # ends on the far one.
    inv_z = dr.rcp(local.z * inv_norm)
    origin = to_world @ mi.Point3f(0, 0, 0)
    ray = mi.Ray3f(mi.Point3f(origin + direction * (NEAR_CLIP * inv_z)), direction)
    ray.maxt = (FAR_CLIP - NEAR_CLIP) * inv_z
    return ray


def light_rotation(angle_deg: float | None):
    """The world rotation about +y applied to every light by ``render(light_angle=...)``."""
    if angle_deg is None:
        return None
    if isinstance(angle_deg, bool) or not isinstance(angle_deg, (int, float, np.floating)) \
            or not math.isfinite(angle_deg):
        raise ValueError(f"render(): light_angle must be a finite number of degrees or None, "
                         f"got {angle_deg!r}")
    return mi.ScalarTransform4f().rotate([0, 1, 0], float(angle_deg))


# ------------------------------------------------------------------------------------------
#  Per-lane parameters of the objects
# ------------------------------------------------------------------------------------------

def _per_lane(values: list, masks: list, kind):
    """A per-lane value: ``values[i]`` where ``masks[i]``; a literal when all values agree."""
    if all(v == values[0] for v in values):
        return kind(values[0])
    result = kind(values[0])
    for value, mask in zip(values[1:], masks[1:]):
        result = dr.select(mask, kind(value), result)
    return result


def _opaque3(kind, values):
    """A 3-vector kernel *input* (not a literal): new light positions reuse the kernel."""
    return kind(*[dr.opaque(mi.Float, float(v)) for v in values])


def _any(masks: list) -> mi.Bool:
    result = masks[0]
    for mask in masks[1:]:
        result = result | mask
    return result


def _object_masks(scene: Scene, mi_scene: mi.Scene, si: mi.SurfaceInteraction3f,
                  hit: mi.Bool) -> list:
    """One lane mask per scene object (the Mitsuba shape index → object index dispatch)."""
    if len(scene.objects) == 1:
        return [hit]
    registry = {shape.id(): dr.reinterpret_array(mi.UInt32, mi.ShapePtr(shape))[0]
                for shape in mi_scene.shapes()}
    shape_index = dr.reinterpret_array(mi.UInt32, si.shape)
    return [hit & (shape_index == registry[f"object_{i}"]) for i in range(len(scene.objects))]


# ------------------------------------------------------------------------------------------
#  Closed-form intersection of analytic shapes (module docstring, "Intersection")
# ------------------------------------------------------------------------------------------

def _affine(obj) -> tuple[np.ndarray, np.ndarray]:
    """(3×3 linear part, translation) of an object's to_world, float64."""
    matrix = np.array(obj.to_world().matrix, dtype=np.float64)
    return matrix[:3, :3], matrix[:3, 3]


def analytic_shape(obj) -> bool:
    """Whether ``render`` can intersect this object in closed form (see the module docstring)."""
    if obj.shape not in ("sphere", "rectangle"):
        return False
    linear, _ = _affine(obj)
    # A mirroring transform (det < 0) makes Mitsuba flip the shape's normals and uv
    # orientation; the closed forms assume a proper one, so those objects go to Mitsuba.
    if np.linalg.det(linear) <= 0:
        return False
    if obj.shape == "rectangle":
        return True
    gram = linear.T @ linear
    scale2 = gram[0, 0]
    return bool(scale2 > 0 and np.allclose(gram, scale2 * np.eye(3), rtol=0,
                                           atol=_SIMILARITY_RTOL * scale2))


_apply = apply_rotation     # ``matrix @ v`` with the (per-object) matrix baked in as literals


def _vector(values) -> mi.Vector3f:
    return mi.Vector3f(*[float(v) for v in np.asarray(values, dtype=np.float32)])


class _Hit:
    """The surface fields shading reads, for one object's closed-form intersection."""

    def __init__(self, t, p, n, uv, dp_du, dp_dv):
        self.t, self.p, self.n, self.uv, self.dp_du, self.dp_dv = t, p, n, uv, dp_du, dp_dv


def _intersect_sphere(obj, ray: mi.Ray3f) -> _Hit:
    linear, translation = _affine(obj)
    center = _vector(translation)
    radius = float(np.linalg.norm(linear[:, 0]))
    d = ray.d
    # Mitsuba's robust form: restart the ray at the foot of the perpendicular from the centre.
    to_center = ray.o - center
    plane_t = dr.dot(-to_center, d) / dr.norm(d)
    origin = (ray.o + d * plane_t) - center
    found, near_t, far_t = mi.math.solve_quadratic(dr.squared_norm(d), 2.0 * dr.dot(origin, d),
                                                   dr.squared_norm(origin) - radius * radius)
    near_t, far_t = near_t + plane_t, far_t + plane_t
    outside = ~((near_t <= ray.maxt) & (far_t >= 0))     # NaN-aware, as Mitsuba
    contains = (near_t < 0) & (far_t > ray.maxt)
    hit = found & ~outside & ~contains
    t = dr.select(hit, dr.select(near_t < 0, far_t, near_t), dr.inf)

    p = ray.o + d * t
    n = dr.normalize(p - center)
    local = _apply(np.linalg.inv(linear), p - center)
    theta = dr.safe_acos(local.z)
    phi = dr.atan2(local.y, local.x)
    phi = dr.select(phi < 0, phi + dr.two_pi, phi)
    uv = mi.Point2f(phi * dr.inv_two_pi, theta * dr.inv_pi)
    dp_du = _apply(linear * (2 * math.pi), mi.Vector3f(-local.y, local.x, 0))
    rd = dr.sqrt(dr.square(local.x) + dr.square(local.y))
    inv_rd = dr.rcp(rd)
    polar = mi.Vector3f(local.z * (local.x * inv_rd), local.z * (local.y * inv_rd), -rd)
    polar = dr.select(rd == 0, mi.Vector3f(1, 0, 0), polar)
    dp_dv = _apply(linear * math.pi, polar)
    return _Hit(t, mi.Point3f(p), n, uv, dp_du, dp_dv)


def _intersect_rectangle(obj, ray: mi.Ray3f) -> _Hit:
    linear, translation = _affine(obj)
    inverse = np.linalg.inv(linear)
    o_local = _apply(inverse, ray.o - _vector(translation))
    d_local = _apply(inverse, ray.d)
    t = -o_local.z / d_local.z            # ±inf or NaN parallel to the plane: no hit below
    x, y = o_local.x + t * d_local.x, o_local.y + t * d_local.y
    hit = (t > 0) & (t <= ray.maxt) & (dr.abs(x) <= 1) & (dr.abs(y) <= 1)
    t = dr.select(hit, t, dr.inf)
    p = ray.o + ray.d * t
    normal = inverse.T @ np.array([0.0, 0.0, 1.0])
    n = _vector(normal / np.linalg.norm(normal))
    uv = mi.Point2f((x + 1) * 0.5, (y + 1) * 0.5)
    return _Hit(t, mi.Point3f(p), n, uv, _vector(2 * linear[:, 0]), _vector(2 * linear[:, 1]))


_ANALYTIC = {"sphere": _intersect_sphere, "rectangle": _intersect_rectangle}


def _analytic_intersection(objects: list, ray: mi.Ray3f):
    """(si, hit, masks) of the nearest closed-form hit over all objects (one kernel)."""
    hits = [_ANALYTIC[obj.shape](obj, ray) for obj in objects]
    best, masks = hits[0].t, [dr.isfinite(hits[0].t)]
    for hit in hits[1:]:
        closer = hit.t < best           # a tie keeps the earlier object, as a first-hit scan
        best = dr.select(closer, hit.t, best)
        masks = [mask & ~closer for mask in masks] + [closer]

    def pick(name, kind):
        value = kind(getattr(hits[0], name))
        for hit, mask in zip(hits[1:], masks[1:]):
            value = dr.select(mask, getattr(hit, name), value)
        return value

    si = dr.zeros(mi.SurfaceInteraction3f)
    si.t = best
    si.p = pick("p", mi.Point3f)
    si.n = pick("n", mi.Vector3f)
    si.sh_frame.n = si.n
    si.uv = pick("uv", mi.Point2f)
    si.dp_du = pick("dp_du", mi.Vector3f)
    si.dp_dv = pick("dp_dv", mi.Vector3f)
    hit = dr.isfinite(best)
    return si, hit, masks


def _check_intersector(intersector, objects) -> bool:
    """Whether to intersect in closed form (True) or with Mitsuba (False)."""
    if not isinstance(intersector, str) or intersector not in INTERSECTORS:
        raise ValueError(f"render(): intersector must be one of {', '.join(INTERSECTORS)}, "
                         f"got {intersector!r}")
    analytic = all(analytic_shape(obj) for obj in objects)
    if intersector == "analytic" and not analytic:
        shapes = sorted({o.shape for o in objects if not analytic_shape(o)})
        raise ValueError(f"render(): intersector='analytic' needs spheres (uniform scale) and "
                         f"rectangles (positive determinant) only; the scene has {shapes}")
    return intersector != "mitsuba" and analytic


# ------------------------------------------------------------------------------------------
#  Shading
# ------------------------------------------------------------------------------------------

def _environment(scene: Scene, d: mi.Vector3f, active: mi.Bool) -> mi.Color3f:
    if scene.environment is None:
        return mi.Color3f(0.0)
    # Every direction reaching here is a unit vector by construction (camera rays and
    # reflections/refractions of unit vectors about unit normals), so the lookup can skip
    # its length-robust normalisation.
    return _scaled(scene, scene.environment.lookup(d, active, assume_unit=True))


def _lights_radiance(scene: Scene, si: mi.SurfaceInteraction3f, d: mi.Vector3f,
                     n: mi.Vector3f, objects: list, masks: list, rotation) -> mi.Color3f:
    """Lambert + normalised modified Phong under the scene's lights (no shadows)."""
    facing = _toward_viewer(d, n)
    to_eye = -d
    albedo = _per_lane([tuple(o.material.color) for o in objects], masks, mi.Color3f)
    phong = [o for o in objects if o.material.kind == "phong"
             and any(c > 0 for c in o.material.specular)]
    if phong:
        specular = _per_lane([tuple(o.material.specular) if o.material.kind == "phong"
                              else (0.0, 0.0, 0.0) for o in objects], masks, mi.Color3f)
        exponent = _per_lane([float(o.material.exponent) for o in objects], masks, mi.Float)
    total = mi.Color3f(0.0)
    for light in scene.lights:
        if light.kind == "point":
            position = mi.ScalarPoint3f(*map(float, light.position))
            if rotation is not None:
                position = rotation @ position
            to_light = _opaque3(mi.Point3f, position) - si.p
            inv_dist2 = dr.rcp(dr.squared_norm(to_light))
            l = to_light * dr.sqrt(inv_dist2)
            irradiance = _opaque3(mi.Color3f, light.intensity) * inv_dist2
        else:
            travel = mi.ScalarVector3f(*map(float, light.direction))
            if rotation is not None:
                travel = rotation @ travel
            l = _opaque3(mi.Vector3f, -dr.normalize(travel))
            irradiance = _opaque3(mi.Color3f, light.irradiance)
        cos_light = dr.dot(facing, l)
        lit = cos_light > 0
        brdf = albedo * dr.inv_pi
        if phong:
            reflected = 2.0 * cos_light * facing - l
            cos_lobe = dr.dot(reflected, to_eye)
            lobe = dr.select(cos_lobe > 0, dr.power(dr.maximum(cos_lobe, 0), exponent), 0)
            brdf = brdf + specular * ((exponent + 2.0) * dr.inv_two_pi) * lobe
        total += dr.select(lit, brdf * irradiance * cos_light, 0.0)
    return total


# ------------------------------------------------------------------------------------------
#  Prefiltered environment lighting (module docstring, "Prefiltered lighting")
# ------------------------------------------------------------------------------------------

class EnvironmentLighting(EnvironmentLight):
    """The renderer's :class:`~diffenv.shading.envlight.EnvironmentLight`: only the parts the
    scene uses, and the conductor Fresnel of Mitsuba's ``roughconductor`` with
    ``material = "none"`` (a constant F = ``reflectance``).

    Attributes:
        prefiltered (PrefilteredCubeMap | None): the GGX chain (level 0 = the cube map, one
            level per requested α), or None when no α was requested.
        sh (mi.Color3f | None): the 9 order-2 SH radiance coefficients, or None.
        dfg (DFGTable): the split-sum environment-BRDF table.
    """

    def __init__(self, env, alphas: tuple, need_sh: bool,
                 cube_resolution: int = PREFILTER_CUBE_RESOLUTION):
        super().__init__(env, tuple(alphas), cube_resolution=int(cube_resolution),
                         diffuse=need_sh)

    def specular(self, n: mi.Vector3f, v: mi.Vector3f, alpha, reflectance) -> mi.Color3f:
        """Split-sum GGX conductor radiance with the constant Fresnel F = ``reflectance``."""
        # F₀ = 1 makes the DFG factor A + B, the single-scattering albedo; the constant
        # Fresnel (Mitsuba's material="none" with specular_reflectance) multiplies it.
        return super().specular(n, v, alpha, 1.0) * reflectance


_LIGHTING_CACHE: "OrderedDict[tuple, tuple]" = OrderedDict()


def clear_lighting_cache() -> None:
    """Forget every cached :class:`EnvironmentLighting` (and the tensors it keeps alive)."""
    _LIGHTING_CACHE.clear()


def _check_alphas(alphas) -> tuple:
    values = tuple(sorted({float(a) for a in alphas}))
    if any(not 0 < a <= 1 for a in values):
        raise ValueError(f"environment_lighting(): every alpha must be in (0, 1], got "
                         f"{list(values)}")
    return values


def environment_lighting(env, alphas=(), need_sh: bool = False,
                         cube_resolution: int = PREFILTER_CUBE_RESOLUTION
                         ) -> EnvironmentLighting:
    """The prefiltered lighting of ``env`` for GGX ``alphas`` (and SH if ``need_sh``), cached.

    Args:
        env (EnvironmentMap): the environment (unscaled; the caller applies the scene's
            ``environment_scale``, the prefilter being linear).
        alphas (iterable of float): GGX α of the rough materials (duplicates are merged).
        need_sh (bool): also project onto order-2 spherical harmonics.
        cube_resolution (int): cube face resolution a non-cube map is resampled to.

    Returns:
        EnvironmentLighting: rebuilt when ``env.data`` is grad-enabled (gradients must reach
        its texels), otherwise looked up in a small cache keyed by the tensor's identity and
        Dr.Jit variable index (module docstring).
    """
    alphas = _check_alphas(alphas)
    data = env.data
    if dr.grad_enabled(data):
        return EnvironmentLighting(env, alphas, need_sh, cube_resolution)
    frame = None if env._to_world is None else tuple(np.asarray(env._to_world).ravel())
    key = (mi.variant(), id(env), type(env).__name__, id(data), data.array.index, frame,
           env.filter, alphas, bool(need_sh), int(cube_resolution))
    entry = _LIGHTING_CACHE.get(key)
    if entry is not None and entry[0] is data:
        _LIGHTING_CACHE.move_to_end(key)
        return entry[1]
    lighting = EnvironmentLighting(env, alphas, need_sh, cube_resolution)
    # The entry holds ``data`` itself so that its id (part of the key) stays unique.
    _LIGHTING_CACHE[key] = (data, lighting)
    while len(_LIGHTING_CACHE) > LIGHTING_CACHE_SIZE:
        _LIGHTING_CACHE.popitem(last=False)
    return lighting


def _toward_viewer(d: mi.Vector3f, n: mi.Vector3f) -> mi.Vector3f:
    """The normal turned toward the viewer (two-sided diffuse/phong shading)."""
    return dr.select(dr.dot(d, n) < 0, n, -n)


def _scaled(scene: Scene, radiance: mi.Color3f) -> mi.Color3f:
    if scene.environment_scale != 1.0:
        return radiance * float(scene.environment_scale)
    return radiance


def _check_scene(scene: Scene) -> None:
    if not isinstance(scene, Scene):
        raise TypeError(f"render(): scene must be a diffenv.Scene, got {type(scene).__name__}")
    for index, obj in enumerate(scene.objects):
        if obj.material.kind not in MATERIALS:
            raise SceneError(f"render(): objects[{index}].material.kind = "
                             f"{obj.material.kind!r}; allowed: {', '.join(MATERIALS)}")
        if obj.material.kind == "glass" and not obj.material.ior > 0:
            raise SceneError(f"render(): objects[{index}].material.ior must be > 0, "
                             f"got {obj.material.ior!r}")
        if obj.material.kind == "rough_mirror" and not 0 < obj.material.alpha <= 1:
            raise SceneError(f"render(): objects[{index}].material.alpha must be a GGX "
                             f"alpha in (0, 1], got {obj.material.alpha!r}")
        if obj.material.kind == "diffuse" and obj.material.lit_by not in (
                "lights", "environment", "both"):
            raise SceneError(f"render(): objects[{index}].material.lit_by = "
                             f"{obj.material.lit_by!r}; allowed: lights, environment, both")
    # Scenes built in Python skip the file loader's checks: the ones that would otherwise end
    # inside Dr.Jit (zero sizes) or silently black (non-finite or zero vectors).
    for index, cam in enumerate(scene.cameras):
        for name in ("width", "height"):
            value = getattr(cam, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise SceneError(f"render(): cameras[{index}].{name} must be an integer >= 1, "
                                 f"got {value!r}")
        if not (isinstance(cam.fov, (int, float)) and 0 < cam.fov < 180):
            raise SceneError(f"render(): cameras[{index}].fov must be in (0, 180) degrees, "
                             f"got {cam.fov!r}")
    if not (isinstance(scene.environment_scale, (int, float))
            and math.isfinite(scene.environment_scale) and scene.environment_scale >= 0):
        raise SceneError(f"render(): environment_scale must be a finite number >= 0, got "
                         f"{scene.environment_scale!r}")
    for index, light in enumerate(scene.lights):
        vector = light.position if light.kind == "point" else light.direction
        if vector is not None and (not np.all(np.isfinite(np.asarray(vector, float)))
                                   or (light.kind == "directional"
                                       and not np.any(np.asarray(vector, float)))):
            raise SceneError(f"render(): lights[{index}] ({light.kind}) needs a finite"
                             f"{' non-zero' if light.kind == 'directional' else ''} "
                             f"{'position' if light.kind == 'point' else 'direction'}, got "
                             f"{tuple(vector)!r}")
        if light.kind not in ("point", "directional"):
            raise SceneError(f"render(): lights[{index}].kind = {light.kind!r}; allowed: "
                             f"point, directional")
        needed = "position" if light.kind == "point" else "direction"
        if getattr(light, needed) is None:
            raise SceneError(f"render(): lights[{index}] ({light.kind}) has no {needed}")


def render(scene: Scene, spp: int = 1, seed: int = 0, camera: int = 0,
           light_angle: float | None = None, jitter: bool = True,
           intersector: str = "auto") -> mi.TensorXf:
    """Render one camera of a scene: linear radiance, ``mi.TensorXf`` of shape [H, W, 3].

    Args:
        scene (Scene): what to render; its ``environment`` and objects' ``bump`` are read now.
        spp (int): samples per pixel (>= 1), stratified, box filter.
        seed (int): seed of the sample pattern (same seed, same image).
        camera (int): index into ``scene.cameras``.
        light_angle (float | None): rotate every light about the world +y axis by this many
            degrees (right-handed: +x turns toward −z), e.g. to animate ``bump_quad``.
        jitter (bool): False puts samples at their strata's centres (deterministic rays, for
            tests); True (default) jitters them.
        intersector (str): ``"auto"`` (closed form when every object is analytic, else
            Mitsuba's ``ray_intersect``), ``"mitsuba"`` or ``"analytic"`` (module docstring).

    Returns:
        mi.TensorXf: [height, width, 3]. Differentiable with respect to every grad-enabled
        map tensor (environment texels, height/normal map texels).

    Raises:
        TypeError, ValueError, diffenv.SceneError: bad scene (materials, cameras, lights,
            environment_scale), spp, seed, camera index, light_angle or intersector (the
            message says which).
    """
    _check_scene(scene)
    spp = _check_spp("render()", spp)
    seed = _check_seed("render()", seed)
    view = scene.camera(camera)
    rotation = light_rotation(light_angle)
    objects = scene.objects
    closed_form = _check_intersector(intersector, objects)

    # ---- prefiltered environment lighting (built only for what the scene uses) -------------
    # (Its gradients no longer depend on the order in which the AD graph reads the texels:
    # maps/prefilter.py evaluates its adjoint, tests/test_prefilter.py::test13.)
    lighting = None
    rough_alphas = [o.material.alpha for o in objects if o.material.kind == "rough_mirror"]
    env_lit = any(lit_by_environment(o.material) for o in objects)
    if scene.environment is not None and (rough_alphas or env_lit):
        lighting = environment_lighting(scene.environment, rough_alphas, need_sh=env_lit)

    ray = primary_rays(view, spp, seed, jitter)
    d = ray.d

    # ---- visibility (closed form or Mitsuba) and object dispatch ---------------------------
    if objects and closed_form:
        si, hit, masks = _analytic_intersection(objects, ray)
    elif objects:
        mi_scene = scene.mitsuba_scene()
        si = mi_scene.ray_intersect(ray)
        hit = si.is_valid()
        masks = _object_masks(scene, mi_scene, si, hit)
    else:
        hit = mi.Bool(False)
        masks = []
    kinds = {obj.material.kind for obj in objects}

    # ---- shading normal (per-object bump maps) ---------------------------------------------
    if objects:
        n = mi.Vector3f(si.sh_frame.n)
        for obj, mask in zip(objects, masks):
            if obj.bump is not None:
                n = dr.select(mask, obj.bump.normal(si), n)

    def kind_mask(*names) -> mi.Bool:
        chosen = [m for o, m in zip(objects, masks) if o.material.kind in names]
        return _any(chosen) if chosen else mi.Bool(False)

    # ---- environment in the mirror direction (and for misses) ------------------------------
    specular_kinds = kinds & {"mirror", "glass"}
    if specular_kinds:
        from .shading import optics
        reflected = optics.reflect(d, n)
        first_dir = dr.select(hit, reflected, d)
        first_active = ~hit | kind_mask("mirror", "glass")
    else:
        first_dir, first_active = d, ~hit
    color = _environment(scene, first_dir, first_active)

    # ---- glass: one refracting interface, Fresnel mix ---------------------------------------
    if "glass" in kinds:
        glass = kind_mask("glass")
        # Only glass lanes read ior, so the choice runs over the glass objects alone.
        glass_pairs = [(o, m) for o, m in zip(objects, masks) if o.material.kind == "glass"]
        ior = _per_lane([float(o.material.ior) for o, _ in glass_pairs],
                        [m for _, m in glass_pairs], mi.Float)
        # optics' convention: n points outside, eta = n_inside / n_outside, either side.
        transmitted, tir = optics.refract(d, n, ior)
        fresnel = optics.fresnel_dielectric(-dr.dot(d, n), ior)
        refracted = _environment(scene, transmitted, glass & ~tir)
        color = dr.select(glass, fresnel * color + (1.0 - fresnel) * refracted, color)

    rough_pairs = [(o, m) for o, m in zip(objects, masks) if o.material.kind == "rough_mirror"]
    env_lit_pairs = [(o, m) for o, m in zip(objects, masks) if lit_by_environment(o.material)]

    # ---- rough mirrors: split-sum GGX ------------------------------------------------------
    if rough_pairs:
        rough = kind_mask("rough_mirror")
        if lighting is not None:
            rough_masks = [m for _, m in rough_pairs]
            alpha = _per_lane([float(o.material.alpha) for o, _ in rough_pairs], rough_masks,
                              mi.Float)
            reflectance = _per_lane([tuple(o.material.color) for o, _ in rough_pairs],
                                    rough_masks, mi.Color3f)
            glossy = _scaled(scene, lighting.specular(n, -d, alpha, reflectance))
            color = dr.select(rough, glossy, color)
        else:
            color = dr.select(rough, 0.0, color)

    # ---- diffuse / phong under the lights and/or the environment ---------------------------
    local_kinds = kinds & {"diffuse", "phong"}
    if local_kinds:
        local = kind_mask("diffuse", "phong")
        local_objects = [o for o in objects if o.material.kind in ("diffuse", "phong")]
        shade = None
        light_lit = [o for o in local_objects if lit_by_lights(o.material)]
        if scene.lights and light_lit:
            shade = _lights_radiance(scene, si, d, n, objects, masks, rotation)
            if len(light_lit) < len(local_objects):
                shade = dr.select(_any([m for o, m in zip(objects, masks)
                                        if lit_by_lights(o.material)]), shade, 0.0)
        if lighting is not None and env_lit_pairs:
            facing = _toward_viewer(d, n)                     # two-sided, as the light model
            env_masks = [m for _, m in env_lit_pairs]
            albedo = _per_lane([tuple(o.material.color) for o, _ in env_lit_pairs], env_masks,
                               mi.Color3f)
            diffuse = _scaled(scene, lighting.diffuse(facing, albedo))
            if len(env_lit_pairs) < len(local_objects):
                diffuse = dr.select(_any(env_masks), diffuse, 0.0)
            shade = diffuse if shade is None else shade + diffuse
        color = dr.select(local, 0.0 if shade is None else shade, color)

    # ---- box filter: one reduction over each pixel's spp consecutive lanes -----------------
    height, width = int(view.height), int(view.width)
    if dr.width(color) != width * height * spp:
        # nothing per-lane touched the colour (no objects and no environment): a black literal
        color = color + dr.zeros(mi.Color3f, width * height * spp)
    if spp == 1:
        return mi.TensorXf(dr.ravel(color), shape=(height, width, 3))
    # Channel-major flattening (order="C" for a (3, N) array: all red lanes, then green, then
    # blue; "F" would interleave r, g, b) is a scatter inside the shading kernel, so the kernel
    # runs once; each channel's lanes then form contiguous blocks of spp samples per pixel, and
    # a single block reduction sums all three.
    planar = dr.ravel(color, order="C")
    dr.eval(planar)
    sums = dr.block_reduce(dr.ReduceOp.Add, planar, spp, mode="evaluated") * (1.0 / spp)
    pixels = dr.unravel(mi.Color3f, sums, order="C")
    return mi.TensorXf(dr.ravel(pixels), shape=(height, width, 3))
