"""Coarse-to-fine fitting, learning-rate schedules and coverage-scaled steps (diffenv.fit).

The resampling between levels keeps a map's values; unseen texels never move; the default
schedule ends lower than a constant rate; a fit interrupted at a level change resumes
exactly; init="targets" back-projects the targets (heights: tests/test_fit_photometric.py).
"""

import json

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import diffenv  # noqa: F401  (sets the variant)
from diffenv.fit import Target, fit, resample, texel_coverage
from diffenv.fit.coverage import backproject, step_scales
from diffenv.fit.pyramid import LevelPlan
from diffenv.fit.schedule import WARMUP_FRACTION, schedule_factor
from diffenv.fit.targets import build_views
from diffenv.maps import CubeMap, CylinderMap, LatLongMap, SphereMap
from diffenv.render import render
from diffenv.scene_toml import scene_from_dict
from diffenv.shading.bump import HeightMap, NormalMap

MIRROR = {"camera": {"origin": [0, 0, 4], "fov": 40, "width": 32, "height": 32},
          "objects": [{"shape": "sphere", "material": "mirror"}],
          "environment": {"type": "cube", "colors": [[1, 0, 0]] * 6}}


def mirror_scene(truth, filter="linear"):
    scene = scene_from_dict(MIRROR)
    scene.environment = CubeMap(truth, filter=filter)
    return scene


def cube_truth(seed=3, n=4):
    return (np.random.default_rng(seed).random((6, n, n, 3)) * 0.9 + 0.1).astype(np.float32)


def array(tensor):
    return np.array(tensor).reshape(tuple(tensor.shape))


# ------------------------------------------------------------------------------------------
#  Resampling between levels
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("map_obj, source, target", [
    (CubeMap(np.ones((6, 2, 2, 3), np.float32)), (6, 5, 5, 3), (6, 10, 10, 3)),
    (CubeMap(np.ones((6, 2, 2, 3), np.float32)), (6, 5, 5, 1), (6, 7, 7, 1)),
    (CubeMap(np.ones((6, 2, 2, 3), np.float32)), (6, 8, 8, 3), (6, 3, 3, 3)),
    (LatLongMap(np.ones((3, 6, 3), np.float32)), (3, 6, 3), (12, 24, 3)),
    (LatLongMap(np.ones((3, 6, 3), np.float32)), (16, 32, 3), (5, 10, 3)),
    (CylinderMap(np.ones((3, 6, 3), np.float32)), (4, 8, 3), (8, 16, 3)),
    (SphereMap(np.ones((4, 4, 3), np.float32)), (5, 5, 3), (9, 9, 3)),
    (HeightMap(np.zeros((2, 2), np.float32)), (4, 6), (8, 12)),
    (HeightMap(np.zeros((2, 2, 1), np.float32)), (8, 8, 1), (4, 4, 1)),
    (NormalMap(np.full((2, 2, 3), 0.5, np.float32)), (4, 4, 3), (8, 8, 3)),
])
def test01_constant_stays_constant(map_obj, source, target):
    """Up- and downsampling a constant (a negative one: θ is log radiance) gives the constant
    at every texel, to float32 rounding (the bilinear weights sum to 1, also across cube
    edges and corners)."""
    out = array(resample(map_obj, np.full(source, -2.75, np.float32), target))
    assert out.shape == target
    # 4 ulp of 2.75: lerp and the tap average round, exactly constant input or not
    np.testing.assert_allclose(out, -2.75, rtol=4 * 2 ** -23, atol=0)


def _texture_function(u, v):
    return np.cos(2 * np.pi * u) * np.cos(np.pi * v) + 0.5 * np.sin(2 * np.pi * u)


def test02_smooth_map_within_interpolation_error():
    """Upsampling samples of a smooth function 2× stays within the bilinear interpolation
    bound (h_x²·max|f_xx| + h_y²·max|f_yy|)/8 of the function at the fine texel centres, in
    each map's texture coordinates: a periodic height map (texel-centred axes) and a lat-long
    map (periodic texel-centred columns, align-corners rows: the pole rows included)."""
    for n in (8, 16, 32):
        y, x = (np.mgrid[0:n, 0:n] + 0.5) / n
        coarse = np.sin(2 * np.pi * x) * np.cos(2 * np.pi * y)
        y, x = (np.mgrid[0:2 * n, 0:2 * n] + 0.5) / (2 * n)
        fine = np.sin(2 * np.pi * x) * np.cos(2 * np.pi * y)
        out = array(resample(HeightMap(np.zeros((2, 2), np.float32)),
                             coarse.astype(np.float32), (2 * n, 2 * n)))
        bound = 2 * (1 / n) ** 2 * 4 * np.pi ** 2 / 8
        assert np.abs(out - fine).max() <= bound, (n, np.abs(out - fine).max(), bound)

        height, width = n, 2 * n
        v, u = np.mgrid[0:height, 0:width] / np.array([height - 1, width])[:, None, None]
        u = u + 0.5 / width
        coarse = _texture_function(u, v)[..., None].repeat(3, axis=-1)
        v, u = np.mgrid[0:2 * height, 0:2 * width] / np.array([2 * height - 1, 2 * width]
                                                                )[:, None, None]
        fine = _texture_function(u + 0.5 / (2 * width), v)[..., None].repeat(3, axis=-1)
        out = array(resample(LatLongMap(np.ones((3, 6, 3), np.float32)),
                             coarse.astype(np.float32), (2 * height, 2 * width, 3)))
        # f_uu ≤ 4π²·1.5 (both terms), f_vv ≤ π²; spacing 1/W in u, 1/(H − 1) in v
        bound = ((1 / width) ** 2 * 6 * np.pi ** 2 + (1 / (height - 1)) ** 2 * np.pi ** 2) / 8
        assert np.abs(out - fine).max() <= bound * 1.001, (n, np.abs(out - fine).max(), bound)


def test03_cube_upsampling_converges():
    """A smooth function of the direction, sampled at the texel centres of a cube map and
    upsampled 2× (seamless bilinear), approaches the function at the fine texel centres as
    1/N² inside the faces (the error falls ≥ 3× per doubling of N; 4× for bilinear
    interpolation of a C² function) and as 1/N at the face edges, where the seamless filter
    takes the neighbouring face's texel as if it lay on this face's grid (≥ 1.7× per
    doubling); everywhere it is ≥ 4× below nearest-texel replication."""
    def sample(n):
        d = np.array(dr.ravel(CubeMap._texel_directions((6, n, n, 3), 0.5, 0.5))).reshape(
            6, n, n, 3)
        f = d[..., 0] + 0.8 * d[..., 1] ** 2 - 0.5 * d[..., 0] * d[..., 2]
        return f[..., None].astype(np.float32)
    inner, whole = [], []
    for n in (8, 16, 32):
        out = array(resample(CubeMap(np.ones((6, 2, 2, 1), np.float32)), sample(n),
                             (6, 2 * n, 2 * n, 1)))
        error = np.abs(out - sample(2 * n))[..., 0]
        inner.append(error[:, 2:-2, 2:-2].max())
        whole.append(error.max())
        nearest = np.abs(sample(n).repeat(2, axis=1).repeat(2, axis=2) - sample(2 * n)).max()
        assert whole[-1] < nearest / 4, (n, whole[-1], nearest)
    assert inner[1] < inner[0] / 3 and inner[2] < inner[1] / 3, inner
    assert whole[1] < whole[0] / 1.7 and whole[2] < whole[1] / 1.7, whole


def test04_downsampling_averages_blocks():
    """Halving a periodic height map box-filters it: each coarse texel is the mean of the
    2×2 fine texels it covers (the taps land on their centres)."""
    fine = np.random.default_rng(5).random((8, 12)).astype(np.float32)
    out = array(resample(HeightMap(np.zeros((2, 2), np.float32)), fine, (4, 6)))
    blocks = fine.reshape(4, 2, 6, 2).mean(axis=(1, 3))
    np.testing.assert_allclose(out, blocks, rtol=1e-6, atol=1e-7)


def test05_level_plans():
    """"auto" halves a 6×128² cube map three times (faces 16, 32, 64, 128), the last level
    getting half of the iterations; small maps or few iterations get one level; a level count
    that would shrink a map below its minimum, or empty levels, are refused."""
    cube = CubeMap(np.ones((6, 2, 2, 3), np.float32))
    plan = LevelPlan.checked("fit()", "auto", 1000, [cube], [(6, 128, 128, 3)])
    assert [s[0][1] for s in plan.shapes] == [16, 32, 64, 128], plan
    assert plan.ends == (167, 333, 500, 1000) and plan.level_of(166) == 0 and \
        plan.level_of(167) == 1 and plan.bounds(3) == (500, 1000)
    assert LevelPlan.checked("fit()", "auto", 1000, [cube], [(6, 8, 8, 3)]).count == 1
    assert LevelPlan.checked("fit()", "auto", 30, [cube], [(6, 128, 128, 3)]).count == 1
    latlong = LatLongMap(np.ones((3, 6, 3), np.float32))
    plan = LevelPlan.checked("fit()", (1, 3), 40, [latlong], [(16, 32, 3)])
    assert plan.ends == (10, 40) and plan.shapes[0][0] == (8, 16, 3)
    with pytest.raises(ValueError, match="levels=4 halves the map of shape"):
        LevelPlan.checked("fit()", 4, 100, [latlong], [(16, 32, 3)])
    with pytest.raises(ValueError, match="leaves a level without iterations"):
        LevelPlan.checked("fit()", 3, 2, [cube], [(6, 64, 64, 3)])
    with pytest.raises(ValueError, match="iteration fractions"):
        LevelPlan.checked("fit()", (1, -1), 100, [cube], [(6, 64, 64, 3)])
    with pytest.raises(ValueError, match="levels must be one of"):
        LevelPlan.checked("fit()", "many", 100, [cube], [(6, 64, 64, 3)])


def test06_schedule_restarts_per_level():
    """warmup_cosine rises linearly over the first WARMUP_FRACTION of each level, from 1/w
    to 1, then falls to ~0 at the level's end; the next level starts over."""
    first, end = 100, 300
    w = int(round(WARMUP_FRACTION * (end - first)))
    factors = [schedule_factor("warmup_cosine", k, first, end) for k in range(first, end)]
    assert factors[0] == pytest.approx(1 / w) and factors[w - 1] == pytest.approx(1.0)
    assert factors[w] == pytest.approx(1.0) and factors[-1] < 1e-3
    assert all(a >= b for a, b in zip(factors[w:], factors[w + 1:])), "not decreasing"
    assert schedule_factor("warmup_cosine", 300, 300, 500) == pytest.approx(1 / w)
    assert schedule_factor("constant", 5, 0, 10) == 1.0


# ------------------------------------------------------------------------------------------
#  Fits
# ------------------------------------------------------------------------------------------

def test07_default_schedule_ends_lower_than_constant():
    """A 6×4² cube map from one mirror-sphere view, noisy (jittered spp 1) gradients, lr 0.1,
    100 iterations, one level: the final map's noise-free loss is ≥ 1.5× lower with the
    default schedule (warmup_cosine) than with a constant rate, whose Adam steps keep
    walking ±lr with the gradient noise."""
    truth = cube_truth()
    scene = mirror_scene(truth, "nearest")
    target = np.array(render(scene, spp=16, jitter=False))
    final = {}
    for schedule in ("constant", "warmup_cosine"):
        scene.environment = CubeMap(truth, filter="nearest")
        fit(scene, [target], iterations=100, lr=0.1, init=0.5, seed=0, schedule=schedule,
            levels=1, log_interval=100, comparison=False)
        final[schedule] = float(np.mean(np.square(np.array(render(scene, spp=16, jitter=False))
                                                  - target)))
    # Measured over fit seeds 0..3: constant / warmup_cosine = 3.2, 4.7, 3.9, 3.4.
    assert final["warmup_cosine"] * 1.5 < final["constant"], final


def test08_unseen_texels_do_not_move():
    """A narrow camera (fov 14°) sees the middle of a mirror sphere only: the reflections
    within ~60° of the camera, a quarter of a 6×8² cube map. With a TV smoothness term (which
    gives unseen texels a gradient) over two levels, the texels texel_coverage finds unseen
    keep their initial value exactly under the coverage floor (FitResult.unseen is that set),
    while seen texels move; without a floor (plain Adam) the unseen ones move too."""
    truth = cube_truth(n=8)
    scene = mirror_scene(truth)
    scene.cameras[0].fov = 14.0
    seen = texel_coverage(scene)
    assert 0.1 < seen.mean() < 0.5, seen.mean()
    target = np.array(render(scene, spp=4))
    start = float(np.array(dr.exp(mi.Float(np.log(np.float32(0.5)))))[0])
    moved = {}
    for floor in (0.1, None):
        scene.environment = CubeMap(truth)
        result = fit(scene, [target], iterations=24, lr=0.05, init=0.5, levels=(1, 1),
                     smoothness=("tv", 0.05), coverage_floor=floor, comparison=False)
        value = array(result.params["environment"])
        moved[floor] = np.abs(value - start).max(axis=-1)
        if floor is not None:
            np.testing.assert_array_equal(result.unseen["environment"], ~seen)
    assert np.all(moved[0.1][~seen] == 0), moved[0.1][~seen].max()
    assert np.median(moved[0.1][seen]) > 0.01, "seen texels should move"
    assert moved[None][~seen].max() > 1e-3, "without the floor TV should move unseen texels"


def test09_step_scales():
    """The step scale is 1 for texels with at least the floor's share of the median
    information, 0 exactly for unseen ones, in between for barely seen ones: the pole rows
    of a lat-long map, whose texels share the few pixels near the pole (√F there is ~8 % of
    the median texel's in this view). A floor of 0 only freezes the unseen texels."""
    scene = scene_from_dict(MIRROR)
    scene.environment = LatLongMap(np.full((16, 32, 3), 0.5, np.float32))
    views = build_views("test", scene, [np.zeros((32, 32, 3), np.float32)], "l2")
    scale, unseen = step_scales(scene, "environment", views, 0.5)
    assert scale.shape == unseen.shape == (16, 32)
    assert np.all(scale[unseen] == 0) and np.all((scale >= 0) & (scale <= 1))
    assert np.median(scale[~unseen]) == 1.0
    assert scale[0].mean() < 0.5 and scale[-1].mean() < 0.5, (scale[0], scale[-1])
    assert np.all(scale[6:10] == 1.0)
    scale, unseen = step_scales(scene, "environment", views, 0.0)
    assert set(np.unique(scale)) <= {0.0, 1.0} and np.all(scale[unseen] == 0)


def test10_resume_across_a_level_change_is_exact(tmp_path):
    """Two levels (6×4², then 6×8²) of 6 iterations each. A fit interrupted right after the
    last coarse iteration (its checkpoint holds the coarse θ and level 0), or right after the
    first fine one, resumes to the uninterrupted fit's maps and losses (to float-atomic
    rounding): the level change is rebuilt from the saved θ by the same seeded steps."""
    truth = cube_truth(n=8)
    target = [Target(np.array(render(mirror_scene(truth), spp=4)), camera=0)]
    settings = dict(iterations=12, lr=0.05, init=0.5, levels=(1, 1), log_interval=4,
                    comparison=False)
    straight = fit(mirror_scene(truth), target, **settings)
    assert straight.level_ends == (6, 12)
    for stop in (6, 7):
        out = tmp_path / f"stop{stop}"

        def interrupt(progress, stop=stop):
            if progress.iteration == stop:
                raise KeyboardInterrupt

        with pytest.raises(KeyboardInterrupt):
            fit(mirror_scene(truth), target, output_dir=out, callback=interrupt, **settings)
        meta = json.loads((out / "metadata.json").read_text())
        assert meta["iterations_completed"] == stop and meta["level"] == (0 if stop == 6 else 1)
        resumed = fit(mirror_scene(truth), target, output_dir=out, resume=True, **settings)
        assert resumed.resumed_from == stop
        # Exact up to the fit's own run-to-run determinism: the gradient's scatter-add uses
        # float atomics whose order varies between runs, so two uninterrupted fits already
        # differ in a few texels by an ulp or so (README, "Determinism"). A resume that lost or
        # repeated a step, or restarted a level, differs by orders of magnitude more.
        np.testing.assert_allclose(array(resumed.params["environment"]),
                                   array(straight.params["environment"]), rtol=1e-6, atol=0)
        np.testing.assert_allclose(resumed.losses, straight.losses, rtol=1e-5, atol=0)


def test11_coarse_level_outputs_have_full_resolution():
    """Progress.params and an interrupted fit's maps are at the map's own resolution while
    the fit is in a coarser level (the coarse θ upsampled)."""
    truth = cube_truth(n=8)
    scene = mirror_scene(truth)
    target = np.array(render(scene, spp=4))
    shapes = []

    def stop(progress):
        shapes.append((progress.level, tuple(progress.params["environment"].shape)))
        if progress.iteration == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        fit(scene, [target], iterations=10, levels=(1, 1), callback=stop, comparison=False)
    assert shapes == [(0, (6, 8, 8, 3))] * 4, shapes      # the start and iterations 1..3
    assert tuple(scene.environment.data.shape) == (6, 8, 8, 3)


def test12_init_from_targets():
    """init="targets" back-projects the targets: for a constant environment every seen
    texel starts at that constant (a weighted average of equal pixels), unseen ones at the
    targets' mean, with either lookup of the differentiated render (its texels "seen" are
    those that lookup reaches); the fit's first loss is then that of the truth, far below a
    flat start. The caller's map keeps its own filter."""
    scene = mirror_scene(np.full((6, 4, 4, 3), 0.7, np.float32))
    target = np.array(render(scene, spp=4))
    views = build_views("test", scene, [target], "l2")
    for lookup in ("nearest", "linear"):
        looked_up = mirror_scene(np.full((6, 4, 4, 3), 0.7, np.float32), filter=lookup)
        # At spp 1 (what fit() uses by default) both passes share their samples too: still
        # an exact average where those samples reach (rtol: float32 sums of ~10² weights).
        for spp in (4, 1):
            start = backproject(scene, "environment", views, spp=spp, filter=lookup)
            seen = texel_coverage(looked_up, spp=spp)
            assert seen.any(), (lookup, spp)
            np.testing.assert_allclose(start[seen], 0.7, rtol=1e-5)
            # the others: filled from reached neighbours (test16) or the targets' mean
            others = start[~seen]
            assert np.all(np.isclose(others, 0.7, rtol=1e-5)
                          | np.isclose(others, target.mean(), rtol=1e-5)), (lookup, spp)
    assert scene.environment.filter == "linear"
    with pytest.raises(ValueError, match="backproject\\(\\): filter must be one of"):
        backproject(scene, "environment", views, filter="cubic")
    losses = {}
    for init in ("targets", 0.2):
        losses[init] = fit(scene, [target], iterations=1, init=init, comparison=False).losses[0]
    assert losses["targets"] < losses[0.2] / 100, losses
    # a height map starts from photometric stereo (tests/test_fit_photometric.py), which
    # needs the targets' lights: a quad under none is refused by name
    quad = scene_from_dict({"camera": MIRROR["camera"], "objects": [
        {"shape": "rectangle", "material": "diffuse", "bump": {"pattern": "bumps"}}]})
    with pytest.raises(ValueError, match="target 0 is lit by no light"):
        fit(quad, [target], params=["objects.0.bump"], init="targets")
    with pytest.raises(ValueError, match="backproject\\(\\): parameter 'objects.0.bump' is "
                                         "a height map"):
        backproject(quad, "objects.0.bump", views)
    quad.objects[0].bump = NormalMap(np.full((4, 4, 3), 0.5, np.float32))
    with pytest.raises(ValueError, match="init 'targets'.*normal map"):
        fit(quad, [target], params=["objects.0.bump"], init="targets")


def test13_command_line_levels_and_floor(tmp_path, capsys):
    """`diffenv fit --levels 1,1 --coverage-floor none --average 0.5 --smoothness tv:0.1
    --smoothness-scale targets` runs two levels without coverage scaling, averaging its
    iterates, with TV relative to the targets (the fingerprint in metadata.json records
    them all); a bad --levels, --coverage-floor or --average is refused naming the flag, with
    status 2."""
    from pathlib import Path

    from diffenv.cli import main
    from diffenv.io import write_image
    scene = str(Path(__file__).resolve().parent.parent / "scenes" / "mirror_sphere.toml")
    target = tmp_path / "t.exr"
    write_image(target, np.full((16, 16, 3), 0.5, np.float32))
    common = ["fit", scene, "--targets", str(target), "--width", "16", "--height", "16",
              "--iterations", "4", "--no-progress"]
    out = tmp_path / "fit"
    status = main(common + ["--levels", "1,1", "--coverage-floor", "none", "--average", "0.5",
                            "--smoothness", "tv:0.1", "--smoothness-scale", "targets",
                            "-o", str(out)])
    assert status == 0, capsys.readouterr().err
    record = json.loads((out / "metadata.json").read_text())["diffenv_fit"]
    assert record["levels"]["ends"] == [2, 4] and record["coverage_floor"] is None, record
    assert record["average"] == 0.5, record
    # relative to the targets: 0.1 × the L2 term of a black render of a 0.5 target (0.25)
    assert record["smoothness"][0][0] == "tv", record
    assert record["smoothness"][0][1] == pytest.approx(0.025, rel=1e-6), record
    for flag, value in (("--levels", "two"), ("--coverage-floor", "high"), ("--average", "x")):
        status = main(common + [flag, value, "-o", str(tmp_path / flag)])
        err = capsys.readouterr().err
        assert status == 2 and f"diffenv fit: {flag} must be" in err, err


def test14_backprojection_passes_share_one_render():
    """The back-projection's two weightings go through one render and two backward passes:
    each equals its own render's gradient (the same samples), so the first pass leaves
    nothing behind in the graph that the second would add."""
    from diffenv.fit.coverage import _weighted_gradient, _weighted_gradients
    scene = mirror_scene(cube_truth(n=8))
    target = np.array(render(scene, spp=4))
    views = build_views("test", scene, [target], "l2")
    weightings = (lambda view, width: 1.0, lambda view, width: view.target)
    shared = _weighted_gradients(scene, "environment", views, weightings, 0, 1)
    for weights, gradient in zip(weightings, shared):
        alone = _weighted_gradient(scene, "environment", views, weights, 0, 1)
        assert np.abs(alone).max() > 0
        # the same float32 atomics, summed in another order (rtol: a few ulp of ~10² terms)
        np.testing.assert_allclose(gradient, alone, rtol=1e-5, atol=1e-6 * np.abs(alone).max())


def test15_nearest_backprojection_is_the_mean_of_each_texels_samples():
    """With nearest lookups the back-projection is the plain mean of the targets over the
    samples that land in each texel: a target rendered from a nearest-filtered map with the
    back-projection's own samples (spp 1, seed 0) holds at each pixel exactly the texel its
    sample reaches, so every texel reached starts at its true value; a bilinear
    back-projection would blend its neighbours in (checked: it does not recover them)."""
    truth = cube_truth(n=8)
    scene = mirror_scene(truth, filter="nearest")
    target = np.array(render(scene, spp=1, seed=0))
    views = build_views("test", scene, [target], "l2")
    seen = texel_coverage(scene, spp=1)
    assert 0.2 < seen.mean() < 1, seen.mean()
    for lookup in ("nearest", "linear"):
        start = backproject(mirror_scene(truth), "environment", views, spp=1, filter=lookup)
        error = np.abs(start[seen] - truth[seen]).max()
        if lookup == "nearest":
            assert error < 1e-5, error    # float32 ratios of sums of equal values
        else:
            assert error > 0.05, error    # truth's texels differ by up to 0.9


def test16_backprojection_fills_holes_from_reached_neighbours():
    """Samples sparser than the texels leave seen texels that no sample reaches: each takes
    its reached 4-neighbours' sums, sweep after sweep, so exactly the texels within
    HOLE_SWEEPS steps of a reached one start at the constant environment's value (not at
    the targets' mean, here lowered by the black background); the rest at that mean."""
    from diffenv.fit.coverage import HOLE_SWEEPS, _weighted_gradient
    from diffenv.fit.prior import texel_neighbours
    constant = np.full((64, 128, 3), 0.7, np.float32)
    scene = scene_from_dict({**MIRROR, "camera": {**MIRROR["camera"], "width": 12,
                                                  "height": 12}})
    scene.environment = LatLongMap(constant)
    target = np.array(render(scene, spp=1, seed=0))
    # a black pixel the fit leaves out (mask 0): in the targets' mean, not in the sums
    target[0, 0] = 0.0
    mask = np.ones(target.shape[:2], np.float32)
    mask[0, 0] = 0.0
    views = build_views("test", scene, [Target(target, mask=mask)], "l2")
    start = backproject(scene, "environment", views, spp=1)
    # the texels the nearest lookup's samples reach, the masked pixel's left out
    ones = _weighted_gradient(scene.replace(environment=LatLongMap(constant, filter="nearest")),
                              "environment", views, lambda view, width: 1.0, 0, 1)
    reached = np.any(ones > 0, axis=-1).ravel()
    index, valid = texel_neighbours(scene.environment, (1, 64, 128))
    near = reached.copy()
    for _ in range(HOLE_SWEEPS):
        near = near | np.any(near[index] & valid, axis=0)
    constant_start = np.all(np.isclose(start, 0.7, rtol=1e-5), axis=-1).ravel()
    assert (near & ~reached).sum() > reached.sum(), "the samples leave holes"
    np.testing.assert_array_equal(constant_start, near)
    np.testing.assert_allclose(start.reshape(-1, 3)[~near], target.mean(), rtol=1e-5)
