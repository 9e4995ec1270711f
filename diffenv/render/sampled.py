"""Unbiased shading of rough mirrors and environment-lit diffuse objects (``estimator="unbiased"``).

The shading functions of :mod:`.shade` with the prefiltered lookups replaced by the Monte
Carlo estimators of :mod:`diffenv.sampling.estimator`: every lane (one camera sample) takes
``splits`` BSDF samples and up to as many samples of the environment's bright set
(:class:`~diffenv.sampling.bright.BrightSampler`), combined by MIS. Rough conductors under
an environment with a bright set also sample the *sky technique*
(:class:`~diffenv.sampling.sky.SkySampler`: the map without its sun, on coarse cells):
a GGX lobe's tails reach the sky's bright half across its horizon, where BSDF samples land
rarely and with large weights (the α 0.05, 0.2 and 0.5 spheres under the seed sky were
1.5–1.8×, 1.6–2.8× and 1.0–1.6× as efficient at 1–16 spp with it,
experiments/unbiased_proto.py; without a sun the conductor pays no light technique at all,
and adding this one cost more than it saved at 1–4 spp, so it is left out there; diffuse
surfaces gained nothing over their control variate: docs/conventions.md §7). A convex
object under a distant environment needs no ray beyond the camera ray, so a shading sample
costs two environment lookups. The uniform numbers are the lanes' scrambled Sobol sequences
(:class:`~diffenv.sampling.qmc.PixelSequence`).

With a parallax proxy (:mod:`diffenv.maps.proxy`) a lookup direction from the hit point is not
the map direction the bright set is sampled in, so only BSDF sampling is used (still
unbiased). Every lookup goes through :meth:`.shade.Surface.environment` (scale, proxy).
Bump-mapped objects keep only the directions Mitsuba's ``bumpmap`` and a closed convex
surface let through (:func:`bump_visibility`, docs/conventions.md §7).

The light techniques (the bright set's tables, the diffuse control variate) are built from
the scene's environment, or, inside :func:`light_tables_from`, from another map of the same
directions: any density whose samples and pdfs agree, and any control variate whose integral
is its own, leave the estimate unbiased, so a fit that changes the environment on every
iteration can rebuild them only now and then (:mod:`diffenv.fit`).
"""

from __future__ import annotations

from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from functools import partial

import drjit as dr
import mitsuba as mi

from ..maps.base import EnvironmentMap
from ..sampling import qmc
from ..sampling.cache import bright_sampler, environment_radiance, sh_control, sky_sampler
from ..sampling.control import ShControl
from ..sampling.estimator import diffuse_unbiased, specular_unbiased
from ..sampling.sky import SkySampler
from ..sampling.texels import Radiance
from ..scene import Scene, lit_by_environment
from ..scene_parts import CLOSED_CONVEX_SHAPES
from .conditional import symbolic_code_allowed
from .shade import (Group, Surface, shade_diffuse_phong, shade_glass, shade_mirror)

__all__ = ["SampledLighting", "prepare_sampled_lighting", "light_tables_from", "splits_for",
           "shade_rough_mirror_unbiased", "shade_environment_diffuse_unbiased", "SHADERS",
           "DEFAULT_SPLITS", "CONDUCTOR_SPLITS", "CONDUCTOR_LIGHT_SAMPLES",
           "CONDUCTOR_SKY_SAMPLES", "bump_visibility"]

#: Shading samples per camera sample (splitting): None chooses per material
#: (:func:`splits_for`).
DEFAULT_SPLITS = None
#: A rough conductor's splits: below ``NARROW_ALPHA`` the highlight of a small sun is where
#: the variance is, and splitting it is cheaper than more camera rays; wider lobes gain less.
NARROW_ALPHA = 0.1
CONDUCTOR_SPLITS = (4, 2)       # (α < NARROW_ALPHA, otherwise)
#: Samples of the bright set per camera sample of a rough conductor (at most its splits),
#: (α < NARROW_ALPHA, otherwise). Two pay on narrow lobes too (4, tried with a
#: full-resolution sky grid and 4 sky samples, cost 3.7× the time for 40 % less error); one
#: cost more error than it saved time on the α 0.2 and α 0.5 spheres.
CONDUCTOR_LIGHT_SAMPLES = (2, 2)
#: Samples of the sky technique per camera sample of a rough conductor, (α < NARROW_ALPHA,
#: otherwise): a narrow lobe meets the sky's horizon in few of its pixels, and a second sky
#: sample there took none of the α 0.05 sphere's error off at 1 spp and 5–14 % at 4–64 spp,
#: for 3–10 % more time (error × time 1.08 / 0.98 / 1.00 / 0.94 at 1 / 4 / 16 / 64 spp,
#: experiments/results/unbiased_proto_narrow_sky.md); on the α 0.2 and 0.5 spheres the sky
#: is most of the error.
CONDUCTOR_SKY_SAMPLES = (1, 2)
#: A diffuse surface's error is mostly its pixel footprint (bump detail, silhouettes), which
#: only more camera samples reduce.
DIFFUSE_SPLITS = 1


@dataclass(frozen=True)
class SampledLighting:
    """What the unbiased shading functions read: the environment's radiance (the map's
    lookup, :class:`~diffenv.sampling.texels.Radiance`), the light techniques and the
    splitting (None: :func:`splits_for` each material)."""

    radiance: Radiance
    lights: tuple
    splits: int | None = DEFAULT_SPLITS
    control: ShControl | None = None       # diffuse surfaces' control variate, or None
    sky: SkySampler | None = None          # rough conductors' sky technique, or None

    def conductor_lights(self) -> tuple:
        """The light techniques of a rough conductor: ``lights`` and the sky technique."""
        return self.lights if self.sky is None else self.lights + (self.sky,)


def splits_for(lighting: SampledLighting, group: Group, conductor: bool
               ) -> tuple[int, int | tuple[int, ...]]:
    """(BSDF samples, light samples) per camera sample of a group of objects:
    ``lighting.splits`` of each when set, else by the group's narrowest lobe
    :data:`CONDUCTOR_SPLITS` and one count per conductor light technique
    (:meth:`SampledLighting.conductor_lights`: :data:`CONDUCTOR_LIGHT_SAMPLES` for the bright
    set, :data:`CONDUCTOR_SKY_SAMPLES` for the sky), or :data:`DIFFUSE_SPLITS`.
    Measured on the seed scenes at equal time (experiments/unbiased_proto.py)."""
    if lighting.splits is not None:
        return lighting.splits, lighting.splits
    if not conductor:
        return DIFFUSE_SPLITS, DIFFUSE_SPLITS
    narrow = 0 if min(float(o.material.alpha) for o in group.objects) < NARROW_ALPHA else 1
    splits = CONDUCTOR_SPLITS[narrow]
    if not lighting.conductor_lights():      # BSDF sampling alone: one loop, no light count
        return splits, splits
    counts = [CONDUCTOR_LIGHT_SAMPLES[narrow]] * len(lighting.lights)
    if lighting.sky is not None:
        counts.append(CONDUCTOR_SKY_SAMPLES[narrow])
    return splits, tuple(min(n, splits) for n in counts)


#: The map the light techniques are built from inside :func:`light_tables_from` (None: the
#: rendered scene's environment).
_TABLE_SOURCE: ContextVar = ContextVar("diffenv_light_table_source", default=None)


@contextmanager
def light_tables_from(environment: EnvironmentMap | None):
    """Build the light techniques of every unbiased render inside the block from
    ``environment`` (an EnvironmentMap, used detached; None: each scene's own), not from the
    rendered scene's environment (module docstring: still unbiased, whatever the map).

    The radiance itself, and its gradients, always come from the rendered scene.
    """
    if environment is not None and not isinstance(environment, EnvironmentMap):
        raise TypeError(f"light_tables_from(): environment must be an EnvironmentMap or None, "
                        f"got {type(environment).__name__}")
    token = _TABLE_SOURCE.set(environment)
    try:
        yield
    finally:
        _TABLE_SOURCE.reset(token)


def prepare_sampled_lighting(scene: Scene, splits: int | None = DEFAULT_SPLITS
                             ) -> SampledLighting | None:
    """The light techniques of the scene's environment (None if no material needs them;
    built from :func:`light_tables_from`'s map inside one)."""
    needs = any(o.material.kind == "rough_mirror" or lit_by_environment(o.material)
                for o in scene.objects)
    if scene.environment is None or not needs:
        return None
    lights, control, sky = (), None, None
    if scene.environment_proxy is None:
        source = _TABLE_SOURCE.get() or scene.environment
        bright = bright_sampler(source)
        lights = (bright,) if bright.count else ()
        if any(lit_by_environment(o.material) for o in scene.objects):
            control = sh_control(source, bright.cutoff)
        if bright.count and any(o.material.kind == "rough_mirror" for o in scene.objects):
            sky = sky_sampler(source)
            sky = sky if sky.power > 0 else None        # a map that is all sun: no sky
    return SampledLighting(environment_radiance(scene.environment), lights, splits, control,
                           sky)


def _pairs(surface: Surface, splits: int):
    lanes = surface.lanes
    sequence = qmc.PixelSequence(lanes.sequence_key, lanes.sample, lanes.spp, lanes.seed,
                                 splits)
    return sequence.pair


def bump_visibility(surface: Surface, group: Group):
    """``d -> mi.Bool``: the directions whose environment reaches a bump-mapped lane; None
    without bump maps (the shading normal's own cosine is then the whole rule).

    * Mitsuba's ``bumpmap`` keeps a direction only on the same side of the unperturbed and
      the bumped normal, (n_s·l)(n'·l) > 0 (src/bsdfs/bumpmap.cpp, ``eval``/``sample``): a
      bumped normal facing away from the viewer (shaded from its back by ``twosided``) gets
      no light from above the unperturbed surface;
    * on a closed convex object a direction below the geometric tangent plane re-enters it
      (the path tracer's ray meets the object: no environment light).
    """
    bumped_objects = _objects(group, lambda o: o.bump is not None)
    if not len(bumped_objects):
        return None
    closed = _objects(bumped_objects, lambda o: o.shape in CLOSED_CONVEX_SHAPES)
    # the lane masks once, here: visible() is traced again for every technique and split
    closed_lanes = closed.mask if len(closed) else None
    other_lanes = ~bumped_objects.mask if len(bumped_objects) < len(group) else None
    si = surface.hits.si
    unperturbed = dr.detach(mi.Vector3f(si.sh_frame.n))
    bumped = dr.detach(surface.n)
    geometric = dr.detach(mi.Vector3f(si.n))

    def visible(d: mi.Vector3f) -> mi.Bool:
        ok = dr.dot(unperturbed, d) * dr.dot(bumped, d) > 0
        if closed_lanes is not None:
            ok &= ~closed_lanes | (dr.dot(geometric, d) > 0)
        if other_lanes is not None:
            ok |= other_lanes
        return ok
    return visible


def _objects(group: Group, keep) -> Group:
    """The objects of ``group`` that ``keep(object)`` accepts, with their lane masks."""
    chosen = [(o, m) for o, m in zip(group.objects, group.masks) if keep(o)]
    return Group([o for o, _ in chosen], [m for _, m in chosen])


def _lookup(surface: Surface):
    origin = surface.lookup_origin()
    return lambda d, active: surface.environment(d, active, origin)


def shade_rough_mirror_unbiased(surface: Surface, group: Group, reflected: mi.Color3f
                                ) -> mi.Color3f:
    """A GGX conductor (Mitsuba's ``roughconductor``) by MIS; black without environment."""
    if surface.lighting is None:
        return mi.Color3f(0.0)
    alpha = group.per_lane(lambda m: float(m.alpha), mi.Float)
    reflectance = group.per_lane(lambda m: tuple(m.color), mi.Color3f)
    splits, light_samples = splits_for(surface.lighting, group, conductor=True)
    return specular_unbiased(_lookup(surface), surface.lighting.conductor_lights(), surface.n,
                             -surface.d, alpha, reflectance, _pairs(surface, splits),
                             group.mask, splits, visible=bump_visibility(surface, group),
                             loop=symbolic_code_allowed(), light_samples=light_samples)


def shade_environment_diffuse_unbiased(surface: Surface, group: Group) -> mi.Color3f:
    """Lambertian reflection of the environment by MIS (two-sided)."""
    albedo = group.per_lane(lambda m: tuple(m.color), mi.Color3f)
    splits, light_samples = splits_for(surface.lighting, group, conductor=False)
    sky, control = surface.lighting.control, None
    if sky is not None:             # scaled as every environment read (Surface.environment)
        control = (lambda d: surface.scaled(sky.value(d)),
                   lambda n: surface.scaled(sky.integral(n)))
    return diffuse_unbiased(_lookup(surface), surface.lighting.lights, surface.toward_viewer(),
                            albedo, _pairs(surface, splits), group.mask, splits,
                            visible=bump_visibility(surface, group), loop=symbolic_code_allowed(),
                            light_samples=light_samples, control=control)


#: The shading functions of ``estimator="unbiased"`` (:data:`.shade.SHADERS`' order).
SHADERS = ((("mirror",), shade_mirror), (("glass",), shade_glass),
           (("rough_mirror",), shade_rough_mirror_unbiased),
           (("diffuse", "phong"), partial(shade_diffuse_phong,
                                          environment_term=shade_environment_diffuse_unbiased)))
