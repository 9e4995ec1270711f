"""Visibility: the first surface each camera ray hits, and which scene object it belongs to.

``intersector="auto"`` intersects in closed form when *every* object is analytic
(:func:`analytic_shape`) and falls back to Mitsuba's ``ray_intersect`` otherwise (meshes, cubes,
disks, cylinders, mirroring or non-similarity transforms); ``"mitsuba"`` always uses Mitsuba and
``"analytic"`` insists on the closed forms. The closed forms build no Mitsuba scene (nor
Embree's BVH, nor the ray-tracing call inside the kernel) and reproduce the surface interaction
Mitsuba 3.9 computes for the same shape (tests/test_render.py compares the two paths):

* sphere (mitsuba3@v3.9.1:src/shapes/sphere.cpp, ``ray_intersect_preliminary_impl`` and the
  differentiable branch of ``compute_surface_interaction``): centre c = to_world·0, radius
  r = |to_world·x̂|; the quadratic is solved from the foot of the perpendicular from c onto
  the ray (Mitsuba's robustness trick), p = o + t·d, n = normalize(p − c), local = to_object·p,
  uv = (φ/2π, θ/π), dp_du = to_world·(−y, x, 0)·2π, dp_dv = to_world·(z cos φ, z sin φ, −r_d)·π
  with (1, 0, 0) where r_d = 0 (the poles).
* rectangle (a two-triangle mesh in Mitsuba 3.9, vertices (±1, ±1, 0), uv = ((x+1)/2, (y+1)/2),
  vertex normals +z): the ray is moved to object space and meets z = 0;
  n = normalize(to_world⁻ᵀ ẑ), dp_du = to_world·(2, 0, 0), dp_dv = to_world·(0, 2, 0)
  (render/mesh.cpp's formula, exact for this parametrisation).

Object masks: one lane mask per scene object (a single object's mask is the hit mask itself,
so a one-object scene has no dispatch code).

Convexity (:func:`convex_shape`) tells the bounce loop (:mod:`.transport`) which objects a
reflected ray cannot meet again: spheres and cubes (convex, under any affine transform) and
rectangles and disks (planar). Open cylinders and meshes may be met again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from .. import _checks
from ..maps.frames import apply_rotation
from ..scene import Scene
from ..scene_parts import CONVEX_SHAPES

__all__ = ["INTERSECTORS", "Hits", "analytic_shape", "convex_shape", "uses_closed_form",
           "trace"]

#: Values of ``render(intersector=...)``.
INTERSECTORS = ("auto", "mitsuba", "analytic")
#: Relative tolerance on a sphere transform's column norms and orthogonality: beyond it the
#: transform is not a similarity and the sphere goes through Mitsuba (which assumes one).
_SIMILARITY_RTOL = 1e-6


@dataclass
class Hits:
    """The first hit of every lane.

    Attributes:
        si (mi.SurfaceInteraction3f | None): the surface interactions (None without objects);
            the closed forms fill ``t``, ``p``, ``n``, ``sh_frame.n``, ``uv``, ``dp_du`` and
            ``dp_dv``.
        hit (mi.Bool): lanes that hit a surface.
        masks (list of mi.Bool): one per scene object, the lanes that hit it (disjoint).
    """

    si: mi.SurfaceInteraction3f | None
    hit: mi.Bool
    masks: list


def _affine(obj) -> tuple[np.ndarray, np.ndarray]:
    """(3×3 linear part, translation) of an object's to_world, float64."""
    matrix = np.array(obj.to_world().matrix, dtype=np.float64)
    return matrix[:3, :3], matrix[:3, 3]


def analytic_shape(obj) -> bool:
    """Whether an object can be intersected in closed form (module docstring): a sphere with a
    similarity transform or a rectangle, either with a positive-determinant transform."""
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


def convex_shape(obj) -> bool:
    """Whether a ray leaving ``obj``'s surface outward can never meet it again (an affine
    image of a convex or planar shape is convex or planar)."""
    return obj.shape in CONVEX_SHAPES


def uses_closed_form(objects: list, intersector: str = "auto") -> bool:
    """Whether ``render(intersector=...)`` intersects ``objects`` in closed form.

    Raises:
        ValueError: an unknown ``intersector``, or ``"analytic"`` with a non-analytic object.
    """
    intersector = _checks.choice("render()", "intersector", intersector, INTERSECTORS)
    analytic = all(analytic_shape(obj) for obj in objects)
    if intersector == "analytic" and not analytic:
        shapes = sorted({o.shape for o in objects if not analytic_shape(o)})
        raise ValueError(f"render(): intersector='analytic' needs spheres (uniform scale) and "
                         f"rectangles (positive determinant) only; the scene has {shapes}")
    return intersector != "mitsuba" and analytic


def trace(scene: Scene, ray: mi.Ray3f, closed_form: bool, active: mi.Bool | None = None
          ) -> Hits:
    """The first hits of ``ray`` in the scene's objects, in closed form or with Mitsuba; lanes
    outside ``active`` (None: all) hit nothing."""
    objects = scene.objects
    if not objects:
        return Hits(None, mi.Bool(False), [])
    if closed_form:
        hits = _closed_form_hits(objects, ray)
        if active is None:
            return hits
        return Hits(hits.si, hits.hit & active, [mask & active for mask in hits.masks])
    mi_scene = scene.mitsuba_scene()
    si = mi_scene.ray_intersect(ray, active=True if active is None else active)
    hit = si.is_valid()
    return Hits(si, hit, _object_masks(scene, mi_scene, si, hit))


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
#  Closed forms (module docstring)
# ------------------------------------------------------------------------------------------

_apply = apply_rotation     # ``matrix @ v`` with the (per-object) matrix baked in as literals


def _vector(values) -> mi.Vector3f:
    return mi.Vector3f(*[float(v) for v in np.asarray(values, dtype=np.float32)])


@dataclass
class _Hit:
    """The surface fields shading reads, for one object's closed-form intersection."""

    t: mi.Float
    p: mi.Point3f
    n: mi.Vector3f
    uv: mi.Point2f
    dp_du: mi.Vector3f
    dp_dv: mi.Vector3f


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


_CLOSED_FORMS = {"sphere": _intersect_sphere, "rectangle": _intersect_rectangle}


def _closed_form_hits(objects: list, ray: mi.Ray3f) -> Hits:
    """The nearest closed-form hit over all objects (one kernel)."""
    hits = [_CLOSED_FORMS[obj.shape](obj, ray) for obj in objects]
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
    return Hits(si, dr.isfinite(best), masks)
