"""The renderer's unbiased estimator (``estimator="unbiased"``, the default) and frozen renders.

Against Mitsuba's path tracer under a sun (expectation, per-pixel Welch t-tests with a Šidák
correction at a false-alarm rate of 1e-3 per family, and 1e-3 for the image mean), gradients
against central finite differences, the prefiltered preview reproducing the images it made
before the unbiased estimator existed (tests/data/prefiltered_images.npz), the scene key, and
``dr.freeze``: a replay equals an unfrozen render bitwise and reads the current inputs.
"""

import dataclasses
import math
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from diffenv import procedural
from diffenv.errors import SceneError
from diffenv.maps import CubeMap, LatLongMap
from diffenv.render import frozen, render
from diffenv.reference.mitsuba_scene import max_depth
from diffenv.render.sampled import prepare_sampled_lighting
from diffenv.scene import Camera, Material, Scene, SceneObject
from diffenv.scene_toml import load_scene, scene_from_dict
from diffenv.shading import HeightMap
from diffenv.testing import texel_gradients
from diffenv.testing.montecarlo import block_agreement, diffenv_runs, mitsuba_runs
from diffenv.testing.gradients import steepest_texel_gradients

from test_sampling import t_two_sided_p

ROOT = Path(__file__).resolve().parent.parent
ALPHA = 1e-3
SUN = (0.4, 0.6, 0.7)


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("DIFFENV_CACHE", str(tmp_path / "cache"))


@pytest.fixture(scope="module")
def sky():
    """A 6° sun of 2·10⁴ (the seed sky's radiance) that a 32-row lat-long map resolves."""
    return procedural.bake(LatLongMap, (32, 64, 3),
                           procedural.Sky(sun_direction=SUN, sun_angular_radius=6.0))


def _scene(env, material, size=16, bump=None, estimator="unbiased", bounces=1):
    camera = Camera(origin=(0.0, 0.0, 4.0), fov=30.0, width=size, height=size)
    return Scene([camera], [SceneObject("sphere", material, bump=bump)], environment=env,
                 bounces=bounces, estimator=estimator)


def _dimples(scale=0.02):
    return HeightMap(procedural.dimples(64, count=60, radius=0.08, seed=3).astype(np.float32),
                     scale=scale)


MATERIALS = {
    "rough_mirror": (Material("rough_mirror", alpha=0.2, color=(0.9, 0.8, 0.7)), False),
    "diffuse": (Material("diffuse", color=(0.7, 0.6, 0.5), lit_by="environment"), False),
    # bumped normals that lean past the geometric horizon: a direction below the sphere's
    # tangent plane re-enters it (black in Mitsuba's path tracer, and in the estimator)
    "bumped diffuse": (Material("diffuse", color=(0.7, 0.6, 0.5), lit_by="environment"), True),
    "bumped rough_mirror": (Material("rough_mirror", alpha=0.3, color=(1, 1, 1)), True),
}


def _p_value(a, b) -> tuple[float, int]:
    """The smallest two-sided p-value of the per-pixel Welch tests (at the fewest degrees of
    freedom: conservative) and the number of tests."""
    agreement = block_agreement(a, b, block=1)
    return t_two_sided_p(agreement.max_t, agreement.min_dof), agreement.tests


@pytest.mark.slow
@pytest.mark.parametrize("kind", list(MATERIALS))
def test_expectation_matches_mitsuba_under_the_sun(sky, kind):
    """32 independent renders of 128 spp by both renderers (Mitsuba: ``path``, the scene's own
    reference translation); every pixel and channel, and the image mean, agree within noise.
    A 1 % error in the estimate fails it."""
    material, bumped = MATERIALS[kind]
    scene = _scene(sky, material, bump=_dimples() if bumped else None)
    ours, theirs = _ours(scene), _theirs(scene)
    p_pixels, tests = _p_value(ours, theirs)
    sidak = 1 - (1 - ALPHA) ** (1 / tests)
    assert p_pixels > sidak, (p_pixels, sidak)
    p_mean, _ = _p_value(ours.mean(axis=(1, 2, 3))[:, None, None, None],
                         theirs.mean(axis=(1, 2, 3))[:, None, None, None])
    assert p_mean > ALPHA
    assert ours.mean() > 0.5       # lit: the test compares something


def _ours(scene, runs=32, spp=128):
    """``runs`` renders of ``spp`` by diffenv, float64."""
    return diffenv_runs(lambda seed: render(scene, spp=spp, seed=seed), runs).astype(np.float64)


def _theirs(scene, runs=32, spp=128):
    """``runs`` renders of ``spp`` of the scene's reference by Mitsuba, float64."""
    return mitsuba_runs(scene, spp, runs).astype(np.float64)


@pytest.mark.slow
def test_a_closed_bump_mapped_sphere_leaks_no_light_into_its_reference(sky):
    """Steep bumps on a lone sphere with the default ``bounces``: the reference path tracer
    stops at max_depth 2, where it agrees with the estimator (same test as above). At
    max_depth 9 Mitsuba's ``bumpmap`` lets rays through the closed surface where the bumped
    normal leans past the geometric one, and light leaks in and out: the same test fails
    (seeded), which is why the default is 2. 64 renders of 128 spp each (twice the test
    above's: the leak is a few pixels of the rim)."""
    material, _ = MATERIALS["bumped diffuse"]
    scene = _scene(sky, material, bump=_dimples(scale=0.1), bounces=Scene([], []).bounces)
    assert scene.bounces == 8 and max_depth(scene) == 2
    ours, theirs = _ours(scene, runs=64), _theirs(scene, runs=64)
    p_pixels, tests = _p_value(ours, theirs)
    sidak = 1 - (1 - ALPHA) ** (1 / tests)
    assert p_pixels > sidak, (p_pixels, sidak)
    scene.reference = dataclasses.replace(scene.reference, max_depth=9)
    assert _p_value(ours, _theirs(scene, runs=64))[0] < sidak


@pytest.mark.parametrize("kind", ["rough_mirror", "diffuse"])
def test_texel_gradients_match_finite_differences(sky, kind):
    """∂(pixels)/∂(texels) by AD against central differences with the same samples. The
    sampling tables and the diffuse control variate are built from the map's data, so the
    FD probes re-use the unperturbed map's (a differentiable render never lets them carry a
    gradient; the control variate's mean is known whatever it is): the estimate is then
    linear in the texels and the two agree to float32 rounding. (The rough mirror samples
    three techniques here: BSDF, bright set and sky.)"""
    base = np.asarray(procedural.bake(
        LatLongMap, (8, 16, 3), procedural.Sky(sun_direction=SUN, sun_angular_radius=20.0)
    ).data)
    material = MATERIALS[kind][0]
    lighting = prepare_sampled_lighting(_scene(LatLongMap(base), material))
    tables = lighting.lights
    assert (lighting.sky is not None) == (kind == "rough_mirror")

    def pixels(tensor):
        import diffenv.render.sampled as sampled
        originals = sampled.bright_sampler, sampled.sh_control, sampled.sky_sampler
        sampled.bright_sampler = lambda env: tables[0]
        sampled.sh_control = lambda env, cutoff: lighting.control
        sampled.sky_sampler = lambda env: lighting.sky
        try:
            image = render(_scene(LatLongMap(tensor), material, size=6), spp=8, seed=4)
        finally:
            sampled.bright_sampler, sampled.sh_control, sampled.sky_sampler = originals
        return image[2:4, 2:4, :].array

    flat = np.argsort(-base.ravel())
    indices = [int(flat[0]), int(flat[5]), int(np.ravel_multi_index((5, 3, 1), base.shape)),
               int(np.ravel_multi_index((2, 8, 2), base.shape))]
    ad, fd = texel_gradients(pixels, base, indices, h=1e-2 * max(float(base.max()), 1.0))
    # linear in the texels: the FD error is float32 rounding of pixel sums (≤ 1e-6 of the
    # largest pixel over h); 1 % + that keeps both within it
    assert np.allclose(ad, fd, rtol=1e-2, atol=1e-4 * np.abs(fd).max()), (ad, fd)
    assert np.abs(ad).max() > 0


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["diffuse", "rough_mirror"])
def test_height_gradients_match_finite_differences(kind):
    """∂(pixels)/∂(height texels) through the bumped normal (f·cos carries it; directions,
    pdfs and MIS weights are detached). With the normal the sampled directions move too, so
    AD and FD are two different estimators of the derivative of the mean (FD the noisier:
    samples crossing the sun's edge and the horizon): compared at 2¹⁸ spp and a wide step."""
    env = procedural.bake(LatLongMap, (32, 64, 3), procedural.Sky(
        sun_direction=SUN, sun_radiance=20.0, sun_angular_radius=15.0))
    material = MATERIALS[kind][0]
    heights = procedural.dimples(8, count=6, radius=0.3, seed=1).astype(np.float32)

    def pixels(tensor):
        scene = _scene(env, material, size=4, bump=HeightMap(tensor, scale=0.05))
        return render(scene, spp=1 << 18, seed=2)[1:3, 1:3, :].array

    ad, fd = steepest_texel_gradients(pixels, heights, count=3, h=0.1)
    # measured: AD within 0.5–7 % of FD over seeds (FD's noise); 12 % + 2 % of the largest.
    # The height field is smooth (pits of radius 0.3), so the wide step's O(h²) error is small.
    assert np.allclose(ad, fd, rtol=0.12, atol=2e-2 * np.abs(fd).max()), (ad, fd)
    assert np.abs(fd).max() > 1e-3


def test_prefiltered_reproduces_the_images_it_made_before():
    """``estimator="prefiltered"`` is the preview it was: the seed scenes at 24², 4 spp, seed 3,
    at the strata's centres (``jitter=False``: the shading alone, whatever the pixel sampling),
    stored by the code that still reproduced bitwise the jittered images rendered before the
    unbiased estimator existed. Bitwise on the CPU backend they were made on; float rounding
    may differ on another backend (1e-5 relative)."""
    stored = np.load(Path(__file__).parent / "data" / "prefiltered_images.npz")
    for name in stored.files:
        scene = load_scene(ROOT / "scenes" / f"{name}.toml")
        for camera in scene.cameras:
            camera.width = camera.height = 24
        image = np.asarray(render(scene, spp=4, seed=3, estimator="prefiltered", jitter=False))
        if mi.variant().startswith("llvm"):
            assert np.array_equal(image, stored[name]), name
        else:
            assert np.allclose(image, stored[name], rtol=1e-5, atol=1e-6), name


def test_estimator_key_default_override_and_errors(sky):
    scene = scene_from_dict({"objects": [{"shape": "sphere", "material": "rough_mirror"}]})
    assert scene.estimator == "unbiased"
    assert scene_from_dict({"estimator": "prefiltered"}).estimator == "prefiltered"
    with pytest.raises(SceneError, match="estimator"):
        scene_from_dict({"estimator": "exact"})
    glossy = _scene(sky, MATERIALS["rough_mirror"][0], size=8)
    a = np.asarray(render(glossy, spp=2, seed=1))
    b = np.asarray(render(glossy, spp=2, seed=1, estimator="prefiltered"))
    glossy.estimator = "prefiltered"
    assert np.array_equal(b, np.asarray(render(glossy, spp=2, seed=1)))
    assert not np.array_equal(a, b)
    with pytest.raises(ValueError, match="estimator must be one of"):
        render(glossy, estimator="exact")
    glossy.estimator = "exact"
    with pytest.raises(SceneError, match="estimator"):
        render(glossy)


# ------------------------------------------------------------------------------------------
#  Frozen renders
# ------------------------------------------------------------------------------------------

def _unfrozen(scene, **kwargs):
    frozen.clear_frozen()           # a plan's first call is never frozen
    return np.asarray(render(scene, **kwargs))


@pytest.mark.parametrize("name", ["glossy_sphere_a02", "orange_sky", "room_cube"])
def test_frozen_renders_equal_unfrozen_ones(name):
    scene = load_scene(ROOT / "scenes" / f"{name}.toml")
    for camera in scene.cameras:
        camera.width = camera.height = 12
    frozen.clear_frozen()
    images = [np.asarray(render(scene, spp=2, seed=s)) for s in (1, 2, 3, 1)]
    assert frozen.recordings() >= 1        # the second call recorded, others replayed
    for seed, image in zip((1, 2, 3, 1), images):
        assert np.array_equal(image, _unfrozen(scene, spp=2, seed=seed)), seed
    assert not np.array_equal(images[0], images[1])


def test_frozen_replay_reads_new_inputs_and_retraces_on_new_plans(np_rng, sky):
    scene = _scene(sky, MATERIALS["rough_mirror"][0], size=8)
    frozen.clear_frozen()
    for _ in range(3):
        render(scene, spp=2, seed=0)
    count = frozen.recordings()
    assert count == 1          # recorded once, replayed since
    # a new sky of the same shape: the same plan, and the image is the new sky's
    scene.environment = LatLongMap(np.asarray(sky.data) * np.float32(0.5))
    render(scene, spp=2, seed=0)
    half = np.asarray(render(scene, spp=2, seed=0))
    assert np.array_equal(half, _unfrozen(scene, spp=2, seed=0))
    # a material parameter or a camera change is a new plan: the image follows it
    scene.objects[0].material = Material("rough_mirror", alpha=0.5, color=(1, 1, 1))
    render(scene, spp=2, seed=0)
    rougher = np.asarray(render(scene, spp=2, seed=0))
    assert np.array_equal(rougher, _unfrozen(scene, spp=2, seed=0))
    scene.cameras[0].fov = 35.0
    render(scene, spp=2, seed=0)
    assert np.array_equal(np.asarray(render(scene, spp=2, seed=0)),
                          _unfrozen(scene, spp=2, seed=0))


def test_frozen_renders_follow_the_light_angle():
    """A light rotation is part of the plan: alternating angles replay their own recordings."""
    scene = load_scene(ROOT / "scenes" / "bump_quad.toml")
    for camera in scene.cameras:
        camera.width = camera.height = 12
    frozen.clear_frozen()
    images = {angle: [np.asarray(render(scene, spp=2, light_angle=angle)) for _ in range(3)]
              for angle in (0.0, 30.0)}
    for angle, rendered in images.items():
        expected = _unfrozen(scene, spp=2, light_angle=angle)
        assert all(np.array_equal(image, expected) for image in rendered), angle
    assert not np.array_equal(images[0.0][0], images[30.0][0])


def test_gradients_through_repeated_renders_are_not_frozen(sky):
    """A grad-enabled map is traced every call (dr.freeze would not record its AD graph):
    the gradient of the third call equals the first's."""
    data = mi.TensorXf(np.asarray(sky.data))
    dr.enable_grad(data)
    scene = _scene(LatLongMap(data), MATERIALS["diffuse"][0], size=6)
    grads = []
    for _ in range(3):
        dr.backward(dr.sum(render(scene, spp=4, seed=5).array))
        grads.append(np.asarray(dr.grad(data)))
        dr.clear_grad(data)
    # the backward pass's atomic scatter-adds into the texels may sum in another order from
    # one call to the next (float rounding); a replayed recording would lose the gradient
    assert np.allclose(grads[0], grads[2], rtol=1e-5, atol=1e-6 * np.abs(grads[0]).max())
    assert np.abs(grads[0]).max() > 0


def test_proxy_scenes_use_bsdf_sampling_only(sky):
    from diffenv.maps.proxy import Proxy
    scene = _scene(sky, MATERIALS["diffuse"][0], size=8)
    scene.environment_proxy = Proxy("sphere", radius=50.0, center=(0.0, 0.0, 0.0))
    assert prepare_sampled_lighting(scene).lights == ()
    image = np.asarray(render(scene, spp=4))
    assert np.all(np.isfinite(image)) and image.mean() > 0


def test_the_sky_technique_is_a_rough_conductors_under_a_sun(sky):
    """Rough conductors under a map with a bright set sample the sky technique as a third
    MIS technique (beside BSDF and bright set); diffuse surfaces, a sunless map and a proxy
    do not (render.sampled's docstring: what it gained and cost in each case)."""
    conductor = prepare_sampled_lighting(_scene(sky, MATERIALS["rough_mirror"][0]))
    assert conductor.sky is not None and len(conductor.lights) == 1
    assert conductor.conductor_lights() == conductor.lights + (conductor.sky,)
    diffuse = prepare_sampled_lighting(_scene(sky, MATERIALS["diffuse"][0]))
    assert diffuse.sky is None and diffuse.conductor_lights() == diffuse.lights
    sunless = procedural.bake(LatLongMap, (32, 64, 3),
                              procedural.Sky(sun_direction=SUN, sun_radiance=0.0))
    bare = prepare_sampled_lighting(_scene(sunless, MATERIALS["rough_mirror"][0]))
    assert bare.lights == () and bare.sky is None
    proxied = _scene(sky, MATERIALS["rough_mirror"][0])
    from diffenv.maps.proxy import Proxy
    proxied.environment_proxy = Proxy("sphere", radius=50.0, center=(0.0, 0.0, 0.0))
    assert prepare_sampled_lighting(proxied).sky is None


# ------------------------------------------------------------------------------------------
#  The command line and compare
# ------------------------------------------------------------------------------------------

def test_cli_estimator_and_compared_estimators(tmp_path, sky):
    from diffenv.cli import main
    from diffenv.compare import compared_estimators
    from diffenv.io import read_image
    out = tmp_path / "glossy.exr"
    scene_file = ROOT / "scenes" / "glossy_sphere_a02.toml"
    assert main(["render", str(scene_file), "-o", str(out), "--width", "8", "--spp", "2",
                 "--estimator", "prefiltered"]) == 0
    scene = load_scene(scene_file)
    for camera in scene.cameras:
        camera.width = camera.height = 8
    expected = np.asarray(render(scene, spp=2, estimator="prefiltered"))
    assert np.allclose(read_image(out), expected, rtol=1e-6, atol=1e-6)
    assert main(["render", str(scene_file), "-o", str(out), "--estimator", "exact"]) == 2
    # compare measures both estimators where a material depends on it, the scene's first
    assert compared_estimators(scene) == ("unbiased", "prefiltered")
    scene.estimator = "prefiltered"
    assert compared_estimators(scene) == ("prefiltered", "unbiased")
    assert compared_estimators(load_scene(ROOT / "scenes" / "mirror_sphere.toml")) == \
        ("unbiased",)
    assert compared_estimators(scene, ["unbiased"]) == ("unbiased",)
    with pytest.raises(ValueError, match="estimators must be one of"):
        compared_estimators(scene, ["exact"])


@pytest.mark.parametrize("kind", ["rough_mirror", "diffuse"])
def test_light_tables_from_another_map_keep_the_expectation(sky, kind):
    """Light techniques built from another map (what a fit renders with between two
    snapshots, diffenv.fit.light_tables: the map up to each texel's change since) change the
    samples, not the expectation: the bright set's samples and pdfs agree whatever its map,
    and the control variate's integral is its own. Per-pixel Welch tests between independent
    seeds, Šidák at 1e-3, as above. (Tables whose sun lies elsewhere are unbiased too, but
    then BSDF samples alone find the true sun: a heavy tail that 2048 samples per pixel
    need not show.)"""
    from diffenv.render.sampled import light_tables_from
    from diffenv.sampling import bright_sampler
    material, _ = MATERIALS[kind]
    scene = _scene(sky, material)
    factors = np.random.default_rng(2).uniform(0.5, 1.5, (32, 64, 1)).astype(np.float32)
    other = LatLongMap(np.asarray(sky.data) * factors)
    ours, theirs = bright_sampler(sky), bright_sampler(other)
    assert theirs.count > 0 and (theirs.count != ours.count or np.abs(
        np.array(theirs._pmf) / np.array(ours._pmf) - 1).max() > 0.1)   # other tables
    own = _ours(scene, spp=64)
    with light_tables_from(other):
        moved = diffenv_runs(lambda seed: render(scene, spp=64, seed=seed + 5000),
                             32).astype(np.float64)
    p_pixels, tests = _p_value(own, moved)
    assert p_pixels > 1 - (1 - ALPHA) ** (1 / tests), p_pixels
    assert own.mean() > 0.5
