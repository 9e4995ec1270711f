"""Silhouette and light-boundary pixels sampled more (diffenv.render.edges): which pixels,
unbiasedness, the variance they remove, passes and host assembly, gradients, defaults and
errors."""

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from diffenv import procedural
from diffenv.maps import LatLongMap
from diffenv.render import edges as edge_module
from diffenv.render import render
from diffenv.render.edges import (EDGE_SAMPLES, LIGHT_CAP_DEGREES, edge_samples_for,
                                  light_boundary_direction, material_edge_samples,
                                  sampled_pixels, silhouette_pixels)
from diffenv.render.intersect import uses_closed_form
from diffenv.render.sampled import prepare_sampled_lighting
from diffenv.scene import Camera, Light, Material, Scene, SceneObject
from diffenv.shading.bump import HeightMap
from diffenv.testing import texel_gradients
from diffenv.testing.montecarlo import block_agreement, diffenv_runs

from test_sampling import t_two_sided_p

ALPHA = 1e-3
DISTANCE, FOV = 4.0, 30.0
DIFFUSE = Material("diffuse", color=(0.7, 0.6, 0.5), lit_by="environment")


@pytest.fixture(scope="module")
def sky():
    return procedural.bake(LatLongMap, (32, 64, 3),
                           procedural.Sky(sun_direction=(0.4, 0.6, 0.7),
                                          sun_angular_radius=6.0))


SUN = (0.4, 0.6, 0.7)


@pytest.fixture(scope="module")
def small_sun():
    """A 3° sun that a 64-row map resolves: its bright set's cap (8.3°) is within
    LIGHT_CAP_DEGREES, the fixture ``sky``'s (16°) is not."""
    return procedural.bake(LatLongMap, (64, 128, 3),
                           procedural.Sky(sun_direction=SUN, sun_angular_radius=3.0))


def _dimples():
    """Dimples a few pixels wide on a 32² film of the unit sphere, steep enough to turn
    facets toward and away from a sun near the terminator."""
    return HeightMap(procedural.dimples(64, count=60, radius=0.08, seed=3).astype(np.float32),
                     scale=0.02)


def _scene(env, material=DIFFUSE, size=16, objects=None):
    camera = Camera(origin=(0.0, 0.0, DISTANCE), fov=FOV, width=size, height=size)
    return Scene([camera], objects or [SceneObject("sphere", material)], environment=env)


def _disc_crossings(size: int) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel of a size² film looking at the unit sphere: whether the silhouette circle
    meets the pixel's closed square (exact), and the covered fraction (64² sub-samples). In
    the image plane z = 1 the silhouette is the circle of radius tan(asin(1/d)) about the
    axis; pixel (row, col) spans x ∈ tan(fov/2)·[1 − 2(col+1)/size, 1 − 2 col/size]."""
    half = math.tan(math.radians(FOV) / 2)
    radius = math.tan(math.asin(1.0 / DISTANCE))
    edges = half * (1 - 2 * np.arange(size + 1) / size)
    low, high = np.minimum(edges[1:], edges[:-1]), np.maximum(edges[1:], edges[:-1])
    nearest = np.where((low < 0) & (high > 0), 0.0, np.minimum(abs(low), abs(high)))
    farthest = np.maximum(abs(low), abs(high))
    near = np.hypot(nearest[:, None], nearest[None, :])
    far = np.hypot(farthest[:, None], farthest[None, :])
    meets = (near <= radius) & (far >= radius)
    k = 64
    sub = half * (1 - 2 * (np.arange(size * k) + 0.5) / (size * k))
    inside = np.hypot(sub[:, None], sub[None, :]) < radius
    return meets, inside.reshape(size, k, size, k).mean(axis=(1, 3))


def test_silhouette_pixels_are_the_pixels_the_rim_crosses(sky):
    """Every pixel found is one the silhouette circle meets (exact geometry), and every pixel
    it cuts into parts of 10–90 % is found (the 5×5 probe points of a pixel, spaced a quarter
    pixel, cannot all miss a part that large); pixels wholly inside or outside never are."""
    size = 40
    scene = _scene(sky, size=size)
    found = np.zeros(size * size, bool)
    found[silhouette_pixels(scene, scene.camera(0), uses_closed_form(scene.objects))] = True
    found = found.reshape(size, size)
    meets, coverage = _disc_crossings(size)
    assert not (found & ~meets).any()
    cut = (coverage > 0.1) & (coverage < 0.9)
    assert cut.sum() > 50 and found[cut].all()
    # Mitsuba's intersector finds the same pixels as the closed form
    through_mitsuba = silhouette_pixels(scene, scene.camera(0), closed_form=False)
    assert np.array_equal(np.flatnonzero(found.ravel()), through_mitsuba)


def test_a_boundary_between_two_objects_is_a_silhouette(sky):
    """Two overlapping spheres: the pixels where the front one hides the back one are found
    too (different objects), and a scene without objects has none."""
    objects = [SceneObject("sphere", DIFFUSE, translate=(-0.5, 0.0, 0.0)),
               SceneObject("sphere", DIFFUSE, translate=(0.5, 0.0, -1.0))]
    scene = _scene(sky, objects=objects, size=32)
    two = set(silhouette_pixels(scene, scene.camera(0), True).tolist())
    front = _scene(sky, objects=objects[:1], size=32)
    one = set(silhouette_pixels(front, front.camera(0), True).tolist())
    assert len(two - one) > 10          # the back sphere's own rim and where it meets the front
    empty = Scene([scene.cameras[0]], [], environment=sky)
    assert silhouette_pixels(empty, empty.camera(0), True).size == 0


def test_extra_samples_keep_the_expectation_and_cut_the_rim_noise(sky):
    """Renders with 4 extra samples per spp at the rim against renders without (independent
    seeds): per-pixel Welch tests, Šidák at 1e-3, agree; the rim pixels' variance over the
    runs falls at least 2× (expected ~5× from the sample count alone: 1 + 4 times the
    samples; 2× leaves room for 48 runs' scatter over ~40 pixels)."""
    scene = _scene(sky)
    rim = silhouette_pixels(scene, scene.camera(0), True)
    _check_extra_samples(scene, 4, rim, rim)


def _check_extra_samples(scene, spp: int, found: np.ndarray, watched: np.ndarray) -> None:
    """48 renders with 4 extra sets of samples in ``found`` against 48 without (independent
    seeds): per-pixel Welch tests agree (Šidák at ALPHA); the ``watched`` pixels' variance
    over the runs falls at least 2×; the other pixels are the same samples, so one seed
    gives them bitwise the same values, and the watched ones differ."""
    runs = 48
    plain = diffenv_runs(lambda s: render(scene, spp=spp, seed=s, edges=0), runs)
    more = diffenv_runs(lambda s: render(scene, spp=spp, seed=s + 5000, edges=4), runs)
    agreement = block_agreement(plain.astype(np.float64), more.astype(np.float64), block=1)
    p = t_two_sided_p(agreement.max_t, agreement.min_dof)
    assert p > 1 - (1 - ALPHA) ** (1 / agreement.tests), p
    variance = [r.reshape(runs, -1, 3)[:, watched].var(axis=0).mean() for r in (plain, more)]
    assert variance[1] < 0.5 * variance[0], variance
    camera = scene.camera(0)
    rest = np.setdiff1d(np.arange(int(camera.width) * int(camera.height)), found)
    a, b = (np.asarray(render(scene, spp=spp, seed=9, edges=e)).reshape(-1, 3)
            for e in (0, 4))
    assert np.array_equal(a[rest], b[rest]) and not np.array_equal(a[watched], b[watched])


def _geometric_cosines(size: int, sun) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel centre of a size² film of the unit sphere (``_scene``'s camera): whether it
    sees the sphere, and the geometric normal's cosine to ``sun`` there (closed form)."""
    half = math.tan(math.radians(FOV) / 2)
    film = half * (2 * (np.arange(size) + 0.5) / size - 1)
    x, y = np.meshgrid(film, -film)          # world +x to the right, +y up (rows top down)
    d = np.stack([x, y, -np.ones_like(x)], axis=-1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    b = d[..., 2] * DISTANCE
    disc = b * b - (DISTANCE ** 2 - 1)
    t = -b - np.sqrt(np.maximum(disc, 0))
    normal = np.array([0, 0, DISTANCE]) + t[..., None] * d
    return disc > 0, normal @ (np.asarray(sun) / np.linalg.norm(sun))


def test_light_boundary_pixels_follow_the_suns_terminator_on_bumps(small_sun, sky):
    """A bump-mapped diffuse sphere under a 3° sun: the direction is the sun's (within its
    cap), the pixels found hold every silhouette pixel and more, and those more lie near the
    terminator (their mean |n·s| at the pixel centre below a third of the disc's: a rule
    that picked pixels at random would give the disc's). Without a bump map, under a sun
    whose cap is too wide, without a sun, or for a bump-mapped mirror: no direction."""
    bumped = SceneObject("sphere", DIFFUSE, bump=_dimples())
    scene = _scene(small_sun, size=32, objects=[bumped])
    direction = light_boundary_direction(scene, prepare_sampled_lighting(scene))
    sun = np.asarray(SUN) / np.linalg.norm(SUN)
    assert direction is not None
    assert math.degrees(math.acos(np.clip(np.dot(direction, sun), -1, 1))) < 3.0
    found = sampled_pixels(scene, scene.camera(0), True, direction)
    rim = silhouette_pixels(scene, scene.camera(0), True)
    assert set(rim.tolist()) <= set(found.tolist())
    more = np.setdiff1d(found, rim)
    assert more.size >= 10, more.size
    inside, cosine = _geometric_cosines(32, SUN)
    disc = np.flatnonzero(inside.ravel())
    assert np.isin(more, disc).all()
    assert np.abs(cosine.ravel()[more]).mean() < np.abs(cosine.ravel()[disc]).mean() / 3
    smooth = _scene(small_sun, size=32)
    dull = procedural.bake(LatLongMap, (64, 128, 3),
                           procedural.Sky(sun_direction=SUN, sun_radiance=0.0))
    mirror = SceneObject("sphere", Material("mirror"), bump=_dimples())
    for other in (smooth, _scene(sky, objects=[bumped]), _scene(dull, objects=[bumped]),
                  _scene(small_sun, objects=[mirror])):
        assert light_boundary_direction(other, prepare_sampled_lighting(other)) is None
    assert LIGHT_CAP_DEGREES < 16.0                       # the fixture sky's cap


def test_light_boundary_samples_keep_the_expectation_and_cut_their_noise(small_sun):
    """The bumped sphere's light-boundary pixels (beyond the silhouette), as the rim's
    (:func:`_check_extra_samples`): the expectation is kept, their variance falls ≥ 2×
    (~5× from the sample count; 2× leaves room for 48 runs' scatter over ~40 pixels, some of
    which vary little: a facet the sun grazes on either side)."""
    scene = _scene(small_sun, size=32, objects=[SceneObject("sphere", DIFFUSE,
                                                            bump=_dimples())])
    direction = light_boundary_direction(scene, prepare_sampled_lighting(scene))
    found = sampled_pixels(scene, scene.camera(0), True, direction)
    more = np.setdiff1d(found, silhouette_pixels(scene, scene.camera(0), True))
    _check_extra_samples(scene, 2, found, more)


def test_passes_and_host_assembly_give_the_same_image(sky):
    """A budget of a few lanes per pass (the rim's extra samples in passes of whole pixels)
    gives the image bitwise, on the device and assembled on the host."""
    scene = _scene(sky, size=12)
    image = np.asarray(render(scene, spp=2, seed=3, edges=4))
    assert np.array_equal(image, np.asarray(render(scene, spp=2, seed=3, edges=4,
                                                   max_lanes=24)))
    host = render(scene, spp=2, seed=3, edges=4, to_numpy=True, max_lanes=30)
    assert np.array_equal(host, image)


def test_texel_gradients_through_the_rim_match_finite_differences():
    """∂(rim pixels)/∂(texels) by AD against central differences. A sky without a sun has
    no bright set, so the estimate (BSDF samples, fixed by the seed) is linear in the texels
    and the two agree to float32 rounding."""
    base = np.asarray(procedural.bake(
        LatLongMap, (8, 16, 3), procedural.Sky(sun_direction=(0.4, 0.6, 0.7),
                                               sun_radiance=0.0)).data)
    material = Material("rough_mirror", alpha=0.3, color=(0.9, 0.8, 0.7))
    probe = _scene(LatLongMap(base), material, size=10)
    rim = mi.UInt32(silhouette_pixels(probe, probe.camera(0), True).astype(np.uint32))

    def pixels(tensor):
        image = render(_scene(LatLongMap(tensor), material, size=10), spp=4, seed=2)
        flat = image.array
        return dr.gather(mi.Float, flat, rim * 3) + dr.gather(mi.Float, flat, rim * 3 + 1)

    indices = [int(np.ravel_multi_index(i, base.shape)) for i in
               ((4, 8, 0), (3, 2, 1), (5, 12, 2), (2, 5, 0))]
    ad, fd = texel_gradients(pixels, base, indices, h=1e-2)
    # linear in the texels: float32 rounding of the pixel sums over h only
    assert np.allclose(ad, fd, rtol=1e-2, atol=1e-4 * np.abs(fd).max()), (ad, fd)
    assert np.abs(ad).max() > 0


def test_defaults_and_errors(sky):
    """Extra samples by material with the unbiased estimator and jittered samples (rough
    conductors only under a bright set); none for the prefiltered preview, deterministic
    rays, mirrors, glass, narrow lobes and a scene that emits nothing."""
    diffuse = SceneObject("sphere", DIFFUSE)
    narrow = SceneObject("sphere", Material("rough_mirror", alpha=0.05))
    wide = SceneObject("sphere", Material("rough_mirror", alpha=0.2))

    def default(objects, estimator="unbiased", jitter=True, environment=sky, bright=True):
        scene = Scene([Camera()], objects, environment=environment)
        return edge_samples_for(None, estimator, jitter, scene, bright)
    assert default([diffuse]) == default([diffuse], bright=False) == EDGE_SAMPLES > 0
    assert default([narrow]) == 0
    assert default([narrow, wide]) == EDGE_SAMPLES
    assert default([narrow, wide], bright=False) == 0     # no sun for the rim to catch
    assert default([diffuse], estimator="prefiltered") == 0
    assert default([diffuse], jitter=False) == 0
    assert default([diffuse], environment=None) == 0
    lit = Scene([Camera()], [diffuse], lights=[Light("point", position=(1.0, 1.0, 3.0))])
    assert edge_samples_for(None, "unbiased", True, lit) == EDGE_SAMPLES
    assert edge_samples_for(3, "prefiltered", False, lit) == 3
    assert material_edge_samples(Material("mirror")) == 0
    assert material_edge_samples(Material("glass")) == 0
    for bad in (-1, 1.5, "4"):
        with pytest.raises(ValueError, match="edges must be an integer >= 0"):
            edge_samples_for(bad, "unbiased", True, lit)


def test_the_pre_pass_runs_once_per_geometry(sky, monkeypatch):
    """A second render of the same scene reads the cached pixels; a moved camera finds new
    ones."""
    scene = _scene(sky, size=8)
    calls = []
    original = edge_module.sampled_pixels
    monkeypatch.setattr(edge_module, "sampled_pixels",
                        lambda *a, **k: calls.append(1) or original(*a, **k))
    edge_module._CACHE.clear()
    render(scene, spp=1, seed=0)
    render(scene, spp=1, seed=1)
    assert len(calls) == 1
    scene.cameras[0].origin = (0.0, 0.5, DISTANCE)
    render(scene, spp=1, seed=0)
    assert len(calls) == 2


def test_the_extra_samples_run_the_films_kernel(sky):
    """The rim's extra sets are a second launch of the film's shading kernel (same hash: one
    compilation, which a first render pays), not a kernel of their own."""
    scene = _scene(sky, size=24)
    dr.eval()
    dr.kernel_history_clear()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        dr.eval(render(scene, spp=2, seed=1, edges=4, freeze=False))
        history = dr.kernel_history([dr.KernelType.JIT])
    largest = max(k["operation_count"] for k in history)
    shading = [k for k in history if k["operation_count"] == largest]
    assert len(shading) == 2 and shading[0]["hash"] == shading[1]["hash"]
    assert {k["size"] for k in shading} == {24 * 24 * 2,
                                            len(silhouette_pixels(scene, scene.camera(0),
                                                                  True)) * 4 * 2}


def test_a_rough_conductor_takes_extra_samples_only_under_a_bright_set(sky):
    """render()'s default for an α = 0.3 conductor: the rim's pixels change (extra samples)
    under the sun, and are bitwise those of edges=0 under the same sky without it."""
    material = Material("rough_mirror", alpha=0.3, color=(0.9, 0.8, 0.7))
    dull = procedural.bake(LatLongMap, (32, 64, 3),
                           procedural.Sky(sun_direction=(0.4, 0.6, 0.7), sun_radiance=0.0))
    for env, extra in ((sky, True), (dull, False)):
        scene = _scene(env, material)
        default = np.asarray(render(scene, spp=2, seed=4))
        plain = np.asarray(render(scene, spp=2, seed=4, edges=0))
        assert np.array_equal(default, plain) != extra


def test_a_fits_renders_take_one_set_per_pixel(sky):
    """fit's renders (fit.targets.render_view) keep edges=0: bitwise the render without extra
    samples, where the default render differs at the rim."""
    import dataclasses as dc

    from diffenv.fit.targets import View, render_view
    scene = _scene(sky)
    fields = {f.name: None for f in dc.fields(View)}
    fields.update(camera=0, light_angle=None, lights=None)
    view = View(**fields)
    fitted = np.asarray(render_view(scene, view, spp=2, seed=6))
    assert np.array_equal(fitted, np.asarray(render(scene, spp=2, seed=6, edges=0)))
    assert not np.array_equal(fitted, np.asarray(render(scene, spp=2, seed=6)))
