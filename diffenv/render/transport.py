"""Specular paths: camera rays reflected and refracted from surface to surface, up to
``bounces`` surface hits, before they read the environment.

:func:`path_radiance` is what :func:`diffenv.render` shades with. Where no path can meet a
surface twice (:func:`needs_bounce_loop` is False: one convex object without solid glass, only
non-specular materials, or ``bounces = 1``) it is the classic one-lookup model of
:func:`.shade.shade` and the kernel holds no loop. Otherwise one symbolic ``dr.while_loop``
(Dr.Jit 1.5; ``max_iterations`` = bounces + 1, which reverse-mode AD needs to record the loop
state) carries every lane's ray, throughput, radiance and hit count:

* a miss adds throughput · L_env (corrected by the environment's proxy when the scene has
  one, :mod:`diffenv.maps.proxy`); the ray leaving the ``bounces``-th hit is intersected too,
  and is black if it meets an object (what Mitsuba's ``path`` does with ``max_depth =
  bounces + 1``, so both converge to the same image);
* mirror: r = d − 2(d·n)n, weight 1 (both sides: docs/conventions.md §7);
* solid glass: one branch of Mitsuba's ``dielectric`` per hit, reflected with probability F,
  refracted otherwise with the 1/η² radiance scaling per crossing
  (:func:`diffenv.shading.optics.sample_dielectric`); its uniform numbers are Owen-scrambled
  Sobol points per pixel (:mod:`diffenv.sampling.qmc`), one sequence per hit count;
* single-interface glass: adds throughput · (1 − F) · L_env(t) at once and continues along r
  with throughput · F (at bounces = 1 this is exactly the refraction map);
* any other material stops the path; after the loop those lanes are intersected once more and
  shaded by the scene's shading functions (:data:`.shade.SHADERS`), outside the loop, times
  their throughput.

Rays leave a surface from Mitsuba's ``spawn_ray`` origin (p offset along the geometric normal
by (1 + max|p|)·2⁻²⁴·1500, on the side the ray goes), so a grazing ray never meets its own
surface again. Masks never enter the loop state (Dr.Jit 1.5's LLVM backend cannot compile the
reverse-mode record of a boolean loop variable): a finished lane is marked by its hit count.
Reverse mode stores the state of every iteration, so its memory grows with ``bounces``.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ..sampling import qmc
from ..scene import Scene
from ..shading import optics
from .camera import Lanes
from .intersect import convex_shape, trace
from .shade import SHADERS, Group, Surface, shade

__all__ = ["needs_bounce_loop", "path_radiance", "SPECULAR_KINDS"]

#: Materials a path continues through; every other material ends it.
SPECULAR_KINDS = ("mirror", "glass")
#: Hit counts of lanes that left the loop: finished, or waiting to be shaded after it.
_DONE = 0xFFFFFFFF
_TO_SHADE = 0xFFFFFFFE
#: Which 2-D sequence of :func:`diffenv.sampling.qmc.sample_pair` the glass branches read.
_BRANCH_PAIR = 7


def _solid_glass(material) -> bool:
    return material.kind == "glass" and material.interfaces == "solid"


def needs_bounce_loop(objects: list, bounces: int) -> bool:
    """Whether a camera path can meet a surface twice (module docstring): ``bounces`` > 1
    and some mirror or glass object whose reflected or refracted rays can meet an object
    again (another object, a non-convex shape, or solid glass's inside)."""
    specular = [o for o in objects if o.material.kind in SPECULAR_KINDS]
    if bounces <= 1 or not specular:
        return False
    return (len(objects) > 1 or any(_solid_glass(o.material) for o in specular)
            or not all(convex_shape(o) for o in specular))


def path_radiance(scene: Scene, lanes: Lanes, ray: mi.Ray3f, closed_form: bool, rotation,
                  lighting, bounces: int, shaders=SHADERS, loop: bool | None = None
                  ) -> mi.Color3f:
    """The radiance every lane's camera ray brings back (module docstring).

    ``loop`` forces the bounce loop on (True) or off (False); None decides by
    :func:`needs_bounce_loop`.
    """
    if not (needs_bounce_loop(scene.objects, bounces) if loop is None else loop):
        hits = trace(scene, ray, closed_form)
        return shade(Surface.at(scene, lanes, ray, hits, rotation, lighting), shaders)
    if not closed_form:
        scene.mitsuba_scene()          # built here: a symbolic loop cannot load a scene
    step = _Step(scene, lanes, closed_form, rotation, lighting, bounces)
    state = (mi.Point3f(ray.o), mi.Vector3f(ray.d), mi.Float(ray.maxt), mi.Color3f(1.0),
             mi.Color3f(0.0), dr.zeros(mi.UInt32, dr.width(ray.d)))
    o, d, maxt, throughput, radiance, depth = dr.while_loop(
        state, lambda *s: s[-1] <= bounces, step, label="diffenv bounces",
        max_iterations=bounces + 1)
    stopped = [o_ for o_ in scene.objects if o_.material.kind not in SPECULAR_KINDS]
    if stopped:
        radiance += _shade_stopped(scene, lanes, mi.Ray3f(o, d, maxt), depth == _TO_SHADE,
                                   closed_form, rotation, lighting, shaders) * throughput
    return radiance


class _Step:
    """The loop body: one surface hit (or environment read) of every active lane."""

    def __init__(self, scene, lanes, closed_form, rotation, lighting, bounces):
        self.scene, self.lanes, self.closed_form = scene, lanes, closed_form
        self.rotation, self.lighting, self.bounces = rotation, lighting, bounces
        self.pixel_seed = qmc.pixel_seed(lanes.sequence_key, lanes.seed)

    def uniform(self, depth: mi.UInt32) -> mi.Float:
        """A uniform number per lane, stratified over each pixel's samples, new per hit."""
        seed = qmc.hash32(self.pixel_seed ^ (depth * 0x9E3779B9 + 0x7F4A7C15))
        return qmc.sample_pair(seed, self.lanes.sample, _BRANCH_PAIR,
                               bits=qmc.index_bits(self.lanes.spp))[0]

    def __call__(self, o, d, maxt, throughput, radiance, depth):
        active = depth <= self.bounces
        ray = mi.Ray3f(o, d, maxt)
        hits = trace(self.scene, ray, self.closed_form, active)
        surface = Surface.at(self.scene, self.lanes, ray, hits, self.rotation, self.lighting)
        miss = active & ~hits.hit
        radiance += dr.select(miss, throughput * surface.environment(d, miss, origin=o), 0.0)
        shaded = hits.hit & (depth < self.bounces)       # hit number bounces + 1 is black
        # a non-specular hit waits for the shading after the loop; a miss is finished
        depth_out = dr.select(active, dr.select(shaded, mi.UInt32(_TO_SHADE), _DONE), depth)
        specular = surface.group(lambda m: m.kind in SPECULAR_KINDS)
        if not len(specular):
            return o, d, maxt, throughput, radiance, depth_out
        going = specular.mask & shaded
        direction, weight, emitted = self.scatter(surface, specular, depth)
        radiance += dr.select(going, throughput * emitted, 0.0)
        spawned = hits.si.spawn_ray(direction)
        o = dr.select(going, spawned.o, o)
        d = dr.select(going, direction, d)
        maxt = dr.select(going, dr.inf, maxt)
        throughput = dr.select(going, throughput * weight, throughput)
        return o, d, maxt, throughput, radiance, dr.select(going, depth + 1, depth_out)

    def scatter(self, surface: Surface, specular: Group, depth: mi.UInt32):
        """(new direction, throughput factor, radiance added now) on the specular lanes."""
        d, n = surface.d, surface.n
        direction, weight, emitted = optics.reflect(d, n), mi.Color3f(1.0), mi.Color3f(0.0)
        solid = specular.where(_solid_glass)
        if len(solid):
            ior = solid.per_lane(lambda m: float(m.ior), mi.Float)
            sampled, factor, _ = optics.sample_dielectric(d, n, ior, self.uniform(depth))
            direction = dr.select(solid.mask, sampled, direction)
            weight = dr.select(solid.mask, factor, weight)
        single = specular.where(lambda m: m.kind == "glass" and m.interfaces == "single")
        if len(single):
            ior = single.per_lane(lambda m: float(m.ior), mi.Float)
            transmitted, tir = optics.refract(d, n, ior)
            fresnel = optics.fresnel_dielectric(-dr.dot(d, n), ior)
            refracted = surface.environment(transmitted, single.mask & ~tir,
                                            origin=surface.hits.si.p)
            emitted = dr.select(single.mask, (1.0 - fresnel) * refracted, emitted)
            weight = dr.select(single.mask, fresnel, weight)
        return direction, weight, emitted


def _shade_stopped(scene, lanes, ray, stopped, closed_form, rotation, lighting, shaders
                   ) -> mi.Color3f:
    """The non-specular surfaces the loop stopped at, shaded by ``shaders`` (black
    elsewhere)."""
    hits = trace(scene, ray, closed_form, stopped)
    surface = Surface.at(scene, lanes, ray, hits, rotation, lighting)
    color = mi.Color3f(0.0)
    for kinds, function in shaders:
        if set(kinds) & set(SPECULAR_KINDS):
            continue
        group = surface.group(lambda m: m.kind in kinds)
        if len(group):
            color = dr.select(group.mask, function(surface, group, mi.Color3f(0.0)), color)
    return color
