"""Specular bounces (diffenv.render.transport): mirror rays traced from surface to surface.

Mitsuba comparisons as in tests/test_glass.py (diffenv.testing.montecarlo: 32 runs each,
Welch t over 4 × 4-pixel blocks; false alarm ≤ 1.6e-4 per comparison).
"""

import numpy as np
import pytest

from diffenv.cli import main
from diffenv.errors import SceneError
from diffenv.io import read_image
from diffenv.maps import LatLongMap
from diffenv.procedural import bake, environment
from diffenv.reference.mitsuba_scene import material_bsdf, max_depth
from diffenv.render import render
from diffenv.render.transport import needs_bounce_loop
from diffenv.scene import Camera, Material, Reference, Scene, SceneObject
from diffenv.scene_toml import scene_from_dict
from diffenv.shading.bump import HeightMap
from diffenv.testing.gradients import steepest_texel_gradients, texel_gradients
from diffenv.testing.montecarlo import block_agreement, diffenv_runs, mitsuba_runs

RUNS, SPP = 32, 64
ENV = bake(LatLongMap, (32, 64, 3), environment("smooth", seed=5))


def concave_mirror(size: int = 24) -> Scene:
    """The inside of an open mirror cylinder seen from above (limitation 2's view)."""
    cam = Camera(origin=(0, 2.2, 3.2), target=(0, 0, 0.5), width=size, height=size)
    cylinder = SceneObject("cylinder", Material("mirror"), rotate=(-90, 0, 0),
                           translate=(0, -0.5, 0))
    return Scene([cam], [cylinder], environment=ENV)


def two_spheres(size: int = 24, gap: float = 0.1, bump=None) -> Scene:
    cam = Camera(origin=(0, 0.5, 5), width=size, height=size)
    spheres = [SceneObject("sphere", Material("mirror"), translate=(-1 - gap / 2, 0, 0),
                           bump=bump),
               SceneObject("sphere", Material("mirror"), translate=(1 + gap / 2, 0, 0))]
    return Scene([cam], spheres, environment=ENV)


@pytest.mark.parametrize("make", [concave_mirror, two_spheres], ids=["concave", "two_spheres"])
def test01_bounces_match_mitsuba(make):
    """The concave mirror and two touching mirror spheres at bounces = 8 have the expectation
    of Mitsuba's path tracer (max_depth 9, two-sided mirrors); at bounces = 1 (classic
    environment mapping, no self- or inter-reflection) the same test fails by far."""
    scene = make()
    assert needs_bounce_loop(scene.objects, 8) and not needs_bounce_loop(scene.objects, 1)
    theirs = mitsuba_runs(scene, SPP, RUNS)
    result = block_agreement(diffenv_runs(lambda s: render(scene, spp=SPP, seed=s), RUNS),
                             theirs)
    assert result.agrees, str(result)
    classic = block_agreement(
        diffenv_runs(lambda s: render(scene, spp=SPP, seed=s, bounces=1), RUNS), theirs)
    assert classic.max_t > 10 * result.max_t, f"bounces 1: {classic}; bounces 8: {result}"


def test02_loop_left_out_exactly_where_no_path_meets_a_surface_twice():
    """One convex object (sphere, cube, rectangle) without solid glass: forcing the loop on
    gives the loop-free image (to float32 rounding of the spawned origins), so leaving it out
    loses nothing; several objects, a concave shape or solid glass need it."""
    from diffenv.render.transport import path_radiance
    from diffenv.render.camera import camera_rays, pixel_lanes
    from diffenv.render.intersect import uses_closed_form
    for obj in (SceneObject("sphere", Material("mirror")),
                SceneObject("cube", Material("mirror"), rotate=(20, 30, 0), scale=0.7),
                SceneObject("sphere", Material("glass", interfaces="single"))):
        scene = Scene([Camera(width=16, height=16)], [obj], environment=ENV)
        assert not needs_bounce_loop(scene.objects, 8)
        lanes = pixel_lanes(scene.cameras[0], 4, 1)
        ray = camera_rays(scene.cameras[0], lanes)
        closed = uses_closed_form(scene.objects)
        images = [np.array(path_radiance(scene, lanes, ray, closed, None, None, 8, loop=loop))
                  for loop in (False, True)]
        # the same reflection; lookups differ only by rounding in the spawned ray
        np.testing.assert_allclose(images[1], images[0], atol=2e-6)
    assert needs_bounce_loop(two_spheres().objects, 2)
    assert needs_bounce_loop(concave_mirror().objects, 2)
    assert needs_bounce_loop([SceneObject("sphere", Material("glass"))], 2)
    diffuse = [SceneObject("sphere", Material("diffuse")), SceneObject("cube", Material("mirror"))]
    assert needs_bounce_loop(diffuse, 8) and not needs_bounce_loop(diffuse[:1] * 2, 8)


def test03_gradients_through_a_bounce_match_fd():
    """Reverse mode through the loop: d(image)/d(texel) of the environment (linear: exact)
    and of a bump map on the first sphere, whose normals steer rays onto the second sphere
    and from there into the environment (non-linear: central differences of step 1e-2)."""
    cam_pixels = 12
    env_data = np.asarray(ENV.data)

    def env_image(tensor):
        return render(two_spheres(cam_pixels).replace(environment=LatLongMap(tensor)),
                      jitter=False).array
    ad, fd = texel_gradients(env_image, env_data, [700, 1300, 2100, 3000], h=0.05)
    # exact for a linear function, up to float32 sums
    np.testing.assert_allclose(ad, fd, rtol=1e-3, atol=1e-4)

    heights = np.random.default_rng(2).random((8, 8)).astype(np.float32)
    weights = np.random.default_rng(3).random((cam_pixels, cam_pixels, 3)).astype(np.float32)

    def bump_image(tensor):
        scene = two_spheres(cam_pixels, bump=HeightMap(tensor, scale=0.02))
        return render(scene, jitter=False).array * weights.ravel()
    ad, fd = steepest_texel_gradients(bump_image, heights, count=4, h=1e-2)
    assert np.abs(ad).min() > 1e-2, "the probed heights must steer bounced rays"
    # float32 sums of ~400 pixels differenced over 2e-2 (~4e-4) and the second-order term
    # of a 1e-2 step (measured < 1 %)
    np.testing.assert_allclose(ad, fd, rtol=0.03, atol=1e-3)


def test04_bounces_setting_and_validation(tmp_path, capsys):
    """``bounces`` (top level, default 8), ``render(bounces=)`` and ``--bounces``; the
    reference's max_depth defaults to bounces + 1 (2 for a lone convex opaque object: see
    test05); values below 1 are refused naming the key."""
    assert Scene([], []).bounces == 8
    two = [{"shape": "sphere", "material": "mirror", "translate": [x, 0, 0]} for x in (-1, 1)]
    scene = scene_from_dict({"bounces": 3, "objects": two})
    assert scene.bounces == 3 and max_depth(scene) == 4
    scene.reference = Reference(max_depth=20)
    assert max_depth(scene) == 20
    for bad in (0, 2.5, "8"):
        with pytest.raises(SceneError, match="bounces"):
            scene_from_dict({"bounces": bad})
    with pytest.raises(ValueError, match="bounces"):
        render(two_spheres(4), bounces=0)
    toml = tmp_path / "two.toml"
    toml.write_text("bounces = 2\n[environment]\ntype = 'latlong'\npattern = 'smooth'\n"
                    "resolution = 8\n[[objects]]\nshape = 'sphere'\nmaterial = 'mirror'\n"
                    "translate = [-1.02, 0, 0]\n[[objects]]\nshape = 'sphere'\n"
                    "material = 'mirror'\ntranslate = [1.02, 0, 0]\n", encoding="utf-8")
    images = []
    for bounces in ("1", "4"):
        out = tmp_path / f"two_{bounces}.exr"
        assert main(["render", str(toml), "-o", str(out), "--width", "12", "--height", "12",
                     "--bounces", bounces]) == 0, capsys.readouterr().err
        images.append(read_image(out))
    # the spheres reflect each other only with bounces > 1
    assert np.abs(images[0] - images[1]).max() > 0.05
    assert main(["render", str(toml), "-o", str(tmp_path / "x.exr"), "--bounces", "0"]) == 2
    assert "--bounces" in capsys.readouterr().err


def test05_mirrors_are_two_sided_in_both_renderers():
    """One rule: a mirror reflects on both sides. The reference wraps its conductor in
    ``twosided``, so Mitsuba shows the inner wall of an open mirror cylinder lit, as diffenv
    does (a bare one-sided conductor would be black there)."""
    bsdf = material_bsdf(Material("mirror"))
    assert bsdf["type"] == "twosided" and bsdf["bsdf"]["type"] == "conductor"
    scene = concave_mirror(16)
    theirs = mitsuba_runs(scene, 16, 1)[0]
    ours = np.array(render(scene, spp=16))
    inner = ours.mean(axis=-1) > 0.2            # pixels diffenv shows lit
    assert inner.mean() > 0.2 and theirs.mean(axis=-1)[inner].mean() > 0.2


@pytest.mark.parametrize("objects, bump, reference, depth", [
    ([("sphere", "diffuse")], True, {}, 2),             # closed convex: nothing to meet again
    ([("cube", "mirror")], False, {}, 2),
    ([("rectangle", "rough_mirror")], True, {}, 2),      # planar
    ([("sphere", "glass")], False, {}, 9),               # paths go through it
    ([("cylinder", "mirror")], False, {}, 9),            # open: its inside is met again
    ([("sphere", "diffuse")], True, {"bump": "displaced"}, 9),   # a displaced mesh
    ([("sphere", "mirror"), ("cube", "mirror")], False, {}, 9),  # they reflect each other
    ([("sphere", "diffuse")], False, {"max_depth": 5}, 5),       # the key always wins
])
def test05_reference_depth_of_a_lone_convex_object(objects, bump, reference, depth):
    """The reference's default max_depth is 2 when no light path can meet a second surface
    (one opaque convex or planar object): a deeper path only follows a ray that went through
    the closed surface (tests/test_unbiased.py: the light it leaks is Mitsuba's artefact)."""
    heights = HeightMap(np.zeros((4, 4), np.float32), scale=0.1) if bump else None
    scene = Scene([Camera()], [SceneObject(shape, Material(kind), bump=heights)
                               for shape, kind in objects], reference=Reference(**reference))
    assert scene.bounces == 8 and max_depth(scene) == depth
