"""diffenv.fit: convergence, resume, interruption, argument checks and NaN guards (small, fast)."""

import json

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import diffenv  # noqa: F401  (sets the variant)
from diffenv.fit import (CHECKPOINT_NAME, GRADIENT_LIMIT, Target, fit, guard_gradient,
                         texel_coverage)
from diffenv.maps import CubeMap, LatLongMap
from diffenv.render import render
from diffenv.scene import Light
from diffenv.scene_toml import scene_from_dict
from diffenv.shading.bump import HeightMap

MIRROR = {"camera": {"origin": [0, 0, 4], "fov": 40, "width": 32, "height": 32},
          "objects": [{"shape": "sphere", "material": "mirror"}],
          "environment": {"type": "cube", "colors": [[1, 0, 0]] * 6}}
QUAD = {"camera": {"origin": [0, 0, 3.5], "fov": 40, "width": 24, "height": 24},
        "objects": [{"shape": "rectangle", "material": "diffuse", "color": [0.7, 0.7, 0.7]}],
        "lights": [{"type": "point", "position": [1, 1, 1], "intensity": [4, 4, 4]}]}
#: Four light sets (one point light each) for the bump fit: lights from four quadrants see
#: slopes along u and along v.
LIGHT_SETS = [[Light("point", position=(sx, sy, 1.0), intensity=(4, 4, 4))]
              for sx in (-1, 1) for sy in (-1, 1)]


def mirror_scene(truth):
    scene = scene_from_dict(MIRROR)
    # Nearest filtering: every seen texel is observed on its own, so the truth is identifiable
    # (bilinear taps of a 3×3 face seen through a narrow cone leave combinations unobserved).
    scene.environment = CubeMap(truth, filter="nearest")
    return scene


def cube_truth(np_rng):
    return (np_rng.random((6, 3, 3, 3)) * 0.9 + 0.1).astype(np.float32)


def mirror_target(truth):
    return np.array(render(mirror_scene(truth), spp=1, jitter=False))


def height_truth():
    y, x = np.mgrid[0:8, 0:8] / 8.0
    return (0.5 * np.sin(2 * np.pi * x) * np.cos(2 * np.pi * y)).astype(np.float32)


def quad_scene(heights):
    scene = scene_from_dict(QUAD)
    scene.objects[0].bump = HeightMap(heights, scale=0.1)
    return scene


def quad_targets(heights):
    scene = quad_scene(heights)
    targets = []
    for lights in LIGHT_SETS:
        scene.lights = lights
        targets.append(Target(np.array(render(scene, jitter=False)), camera=0, lights=lights))
    return targets


def test01_environment_fit_converges(np_rng):
    """A 6×3² cube map is recovered from one mirror-sphere view: the loss falls ≥ 100× and the
    texels the view sees come within 0.05 of the truth."""
    truth = cube_truth(np_rng)
    scene = mirror_scene(truth)
    result = fit(scene, [mirror_target(truth)], iterations=150, lr=0.05, init=0.5, jitter=False,
                 log_interval=50)
    # Noise-free (jitter=False) target and renders: the loss can reach ~0; a 100× fall is far
    # beyond what a stalled or sign-flipped fit gives (it would stay within ~2× of the start).
    assert result.losses[-1] < result.losses[0] / 100, \
        f"loss {result.losses[0]} -> {result.losses[-1]}"
    seen = texel_coverage(scene, spp=1)
    fitted = np.array(result.params["environment"]).reshape(truth.shape)
    error = np.abs(fitted - truth)[seen].max()
    # 0.05 is 5 % of the radiance range (0.1..1); the initial error is up to 0.5.
    assert seen.sum() >= 40 and error < 0.05, f"seen={seen.sum()}, max error={error}"
    assert np.array_equal(np.array(scene.environment.data), np.array(result.params["environment"]))


def test02_height_fit_converges():
    """An 8×8 height map is recovered (up to the unobservable constant) from four images of a
    diffuse quad under four point lights: loss falls ≥ 20×, height error < 0.1 of amplitude 0.5."""
    truth = height_truth()
    scene = quad_scene(np.zeros_like(truth))
    result = fit(scene, quad_targets(truth), params=["objects.0.bump"], iterations=120, lr=0.03,
                 jitter=False, log_interval=60)
    assert result.losses[-1] < result.losses[0] / 20, \
        f"loss {result.losses[0]} -> {result.losses[-1]}"
    fitted = np.array(result.params["objects.0.bump"]).reshape(truth.shape)
    error = np.abs((fitted - fitted.mean()) - (truth - truth.mean())).max()
    # 0.1 = 20 % of the amplitude, at the worst texel; the flat start is off by 0.5.
    assert error < 0.1, f"max height error {error} (amplitude 0.5)"


def test03_resume_matches_uninterrupted(np_rng, tmp_path):
    """Interrupting (KeyboardInterrupt from the callback) after 7 of 12 iterations saves a
    checkpoint; resuming from it reproduces the uninterrupted run (same kernels, same seeds,
    Adam moments and step count restored) to float rounding."""
    truth = cube_truth(np_rng)
    image = mirror_target(truth)
    # Two targets for one camera (views_per_iteration=1 draws one per iteration at random).
    target = [Target(image, camera=0), Target(image, camera=0, weight=2.0)]
    settings = dict(iterations=12, lr=0.05, init=0.5, log_interval=4, spp=2,
                    views_per_iteration=1)
    straight = fit(mirror_scene(truth), target, **settings)

    def stop_at_seven(progress):
        if progress.iteration == 7:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        fit(mirror_scene(truth), target, output_dir=tmp_path, callback=stop_at_seven,
            **settings)
    meta = json.loads((tmp_path / "metadata.json").read_text())
    assert meta["interrupted"] and meta["iterations_completed"] == 7, meta
    assert (tmp_path / CHECKPOINT_NAME).is_file() and (tmp_path / "environment.exr").is_file()
    calls = []
    resumed = fit(mirror_scene(truth), target, output_dir=tmp_path, resume=True,
                  callback=lambda progress: calls.append(progress.iteration), **settings)
    assert resumed.resumed_from == 7 and resumed.iterations == 12
    assert calls == list(range(8, 13)), f"a resumed fit reports no start: {calls}"
    a, b = np.array(straight.params["environment"]), np.array(resumed.params["environment"])
    # Usually bitwise equal; but the texel gradients are scatter-adds whose atomic order across
    # CPU threads can vary between runs (float addition is not associative), which changes the
    # last bits. 1e-5 relative is ~100 float32 ulps, far below one Adam step (lr = 0.05 in log).
    assert np.allclose(a, b, rtol=1e-5, atol=0), f"max difference {np.abs(a - b).max()}"
    assert np.allclose(straight.losses, resumed.losses, rtol=1e-5, atol=0), \
        (straight.losses, resumed.losses)
    rows = (tmp_path / "loss.csv").read_text().strip().splitlines()
    assert len(rows) == 13, f"loss.csv has {len(rows)} lines, expected header + 12"
    assert json.loads((tmp_path / "metadata.json").read_text())["interrupted"] is False


def test04_resume_refuses_changed_settings(np_rng, tmp_path):
    """Resuming with a different learning rate, target image or target weight is refused,
    naming the setting."""
    truth = cube_truth(np_rng)
    target = mirror_target(truth)
    fit(mirror_scene(truth), [target], iterations=2, lr=0.05, output_dir=tmp_path,
        comparison=False)
    with pytest.raises(ValueError, match="lr: checkpoint"):
        fit(mirror_scene(truth), [target], iterations=4, lr=0.05 / 5, output_dir=tmp_path,
            resume=True)
    changed = np.array(target, copy=True)
    changed[0, 0, 0] += 1e-3
    for other in (changed, Target(target, weight=2.0)):
        with pytest.raises(ValueError, match="targets: checkpoint"):
            fit(mirror_scene(truth), [other], iterations=4, lr=0.05, output_dir=tmp_path,
                resume=True)


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(params=["objects.0.bumpy"]), ValueError, "unknown parameter name 'objects.0.bumpy'"),
    (dict(params=["objects.0.bump"]), ValueError, "object 0 has no bump map"),
    (dict(lr=-0.1), ValueError, "lr for 'environment' must be a finite number > 0, got -0.1"),
    (dict(lr={"sky": 0.1}), ValueError, "lr names unknown parameter"),
    (dict(iterations=0), ValueError, "iterations must be an integer >= 1, got 0"),
    (dict(loss="l3"), ValueError, "loss must be one of"),
    (dict(smoothness=("tvv", 1.0)), ValueError, "smoothness for 'environment'"),
    (dict(parameterization={"environment": "sqrt"}), ValueError, "parameterization for"),
    (dict(resume=True), ValueError, "resume=True needs output_dir"),
])
def test05_bad_arguments(np_rng, kwargs, error, match):
    """Bad parameter names, learning rates, iteration counts and options raise clear errors."""
    truth = cube_truth(np_rng)
    with pytest.raises(error, match=match):
        fit(mirror_scene(truth), [np.zeros((32, 32, 3), np.float32)], **kwargs)


def test06_bad_targets(np_rng, tmp_path):
    """Targets of the wrong size, for a missing camera, non-finite or missing are refused."""
    scene = mirror_scene(cube_truth(np_rng))
    with pytest.raises(ValueError, match=r"has shape \[16, 32, 3\], but camera 0 renders"):
        fit(scene, [np.zeros((16, 32, 3), np.float32)])
    with pytest.raises(ValueError, match="targets\\[1\\] is for camera 1, but the scene has 1"):
        fit(scene, [np.zeros((32, 32, 3), np.float32)] * 2)
    bad = np.zeros((32, 32, 3), np.float32)
    bad[3, 4, 1] = np.nan
    with pytest.raises(ValueError, match="1 NaN/Inf values"):
        fit(scene, [bad])
    with pytest.raises(FileNotFoundError, match="missing.exr"):
        fit(scene, [tmp_path / "missing.exr"])
    with pytest.raises(ValueError, match="mask excludes every pixel"):
        fit(scene, [Target(np.zeros((32, 32, 3), np.float32), mask=np.zeros((32, 32)))])


def test07_stiff_case_stays_finite(tmp_path):
    """A sun 1e6 times brighter than the sky, L2 loss, lr = 5 (absurdly high) and a linear and
    a log parameterisation: every parameter stays finite and inside its bounds."""
    height = 8
    sky = np.full((height, 2 * height, 3), 0.2, np.float32)
    sky[2, 5] = 2e5            # one sun texel, 1e6 × the sky
    scene = scene_from_dict(MIRROR)
    scene.environment = LatLongMap(sky)
    target = np.array(render(scene, spp=2))
    for parameterization in ("log", "linear"):
        scene.environment = LatLongMap(np.full_like(sky, 0.5))
        result = fit(scene, [target], iterations=15, lr=5.0, spp=2, log_interval=5,
                     parameterization=parameterization, smoothness=("tv", 1e3))
        value = np.array(result.params["environment"])
        assert np.all(np.isfinite(value)), f"{parameterization}: non-finite texels"
        # Bounds of the default radiance_range = (1e-6, 1e12), with float32 rounding of exp().
        assert value.min() >= 0 and value.max() <= 1.0001e12, (value.min(), value.max())
        assert np.all(np.isfinite(result.losses)), result.losses


def test08_nan_gradient_is_guarded(np_rng):
    """The gradient guard turns NaN/Inf gradient entries into 0 and clamps huge ones (so Adam's
    squared gradient stays finite); a fit whose loss overflows to Inf keeps finite parameters."""
    theta = mi.TensorXf(np.zeros(5, np.float32))
    dr.enable_grad(theta)
    dr.set_grad(theta, mi.TensorXf(np.array([np.nan, np.inf, -np.inf, 1e30, 0.5], np.float32)))
    replaced = guard_gradient(theta)
    grad = np.array(dr.grad(theta))
    assert int(replaced[0]) == 3, f"replaced {replaced}, expected 3"
    assert np.array_equal(grad, np.array([0, 0, 0, GRADIENT_LIMIT, 0.5], np.float32)), grad
    assert np.isfinite(np.float32(GRADIENT_LIMIT) ** 2), "the clamp must keep g² finite"

    truth = cube_truth(np_rng) * 3e19        # Σ of squared residuals overflows float32
    target = mirror_target(truth)
    result = fit(mirror_scene(truth), [target], iterations=3, lr=0.1, init=1.0, jitter=False,
                 parameterization="linear", radiance_range=(1e-6, 1e30))
    assert np.isinf(result.losses[0]), f"the loss should overflow, got {result.losses[0]}"
    assert np.all(np.isfinite(np.array(result.params["environment"]))), "non-finite parameters"


def test09_kernels_reused_across_iterations(np_rng):
    """From iteration 4 on, every kernel an iteration launches is a cache hit although the lr
    (cosine schedule), the seeds and Adam's step count change every iteration: they are opaque
    inputs, not literals baked into the code (a baked value would compile a new kernel)."""
    truth = cube_truth(np_rng)
    compiled = {}

    def watch(progress):
        kernels = dr.kernel_history([dr.KernelType.JIT])     # reading clears the history
        compiled[progress.iteration] = (len(kernels),
                                        sum(1 for k in kernels if not k["cache_hit"]))

    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        dr.kernel_history_clear()
        fit(mirror_scene(truth), [mirror_target(truth)], iterations=8, lr=0.05,
            schedule="cosine", log_interval=3, callback=watch)
    late = {k: v for k, v in compiled.items() if k >= 4}
    assert all(launched > 0 and misses == 0 for launched, misses in late.values()), compiled


def test10_outputs_written(np_rng, tmp_path):
    """A fit with an output folder writes the map (EXR + npy), loss CSV and plot, the
    comparison image and metadata; the EXR cross holds the fitted faces."""
    from diffenv.io import read_image
    truth = cube_truth(np_rng)
    result = fit(mirror_scene(truth), [mirror_target(truth)], iterations=3, lr=0.05,
                 output_dir=tmp_path, smoothness=("laplacian", 0.1), schedule="exponential")
    names = {p.name for p in tmp_path.iterdir()}
    expected = {"environment.exr", "environment.npy", "loss.csv", "loss.png", "comparison.png",
                "metadata.json", CHECKPOINT_NAME}
    assert expected <= names, names
    cross = read_image(tmp_path / "environment.exr")
    fitted = np.array(result.params["environment"]).reshape(truth.shape)
    np.testing.assert_array_equal(CubeMap.from_cross(cross).faces(), fitted)
    assert np.all(result.smoothness_losses > 0) and result.learning_rates[-1] < 0.05
    # Init from the written file reproduces the fitted map exactly (round trip of .npy); the
    # prior is off: its step does not scale with lr (diffenv/fit/prior.py).
    again = fit(mirror_scene(truth), [mirror_target(truth)], iterations=1, lr=1e-30,
                init=str(tmp_path / "environment.npy"), parameterization="linear",
                coverage_prior=None)
    assert np.allclose(np.array(again.params["environment"]).reshape(truth.shape), fitted,
                       rtol=0, atol=1e-6), "init from .npy did not restore the map"


def test11_decorrelated_gradient_keeps_the_truth():
    """Started at the true lat-long checker with a 256-spp target and spp = 1 jittered renders,
    the decorrelated fit (independent primal and gradient samples) stays near the truth, while
    the shared-sample one drifts ≥ 2× further: its gradient is that of E[(x − y)²], which also
    minimises the render's variance and flattens the checker's edges (diffenv/fit/loss.py)."""
    from diffenv import procedural
    height = 8
    truth = np.array(procedural.bake(LatLongMap, (height, 2 * height, 3),
                                     procedural.environment("checker", squares=2)).data)
    camera = {"origin": [0, 0, 4], "fov": 40, "width": 24, "height": 24}
    scene = scene_from_dict({"camera": camera, "objects": MIRROR["objects"]})
    scene.environment = LatLongMap(truth)
    target = np.array(render(scene, spp=256, seed=7))
    seen = texel_coverage(scene, spp=4, threshold=0.05)
    drift = {}
    for decorrelate in (True, False):
        scene.environment = LatLongMap(truth)
        result = fit(scene, [target], iterations=60, lr=0.02, parameterization="linear",
                     decorrelate=decorrelate, log_interval=60, comparison=False)
        fitted = np.array(result.params["environment"]).reshape(truth.shape)
        drift[decorrelate] = float(np.sqrt(np.mean(np.square(fitted - truth)[seen])))
    # Measured over fit seeds 0..4: decorrelated RMS drift 0.023..0.030 (Adam's noise walk at
    # lr 0.02), shared 0.067..0.079; 0.045 and the factor 2 leave margin on both sides.
    assert drift[True] < 0.045, f"decorrelated drift {drift[True]:.4f} (expected < 0.045)"
    assert drift[False] > 2 * drift[True], \
        f"shared drift {drift[False]:.4f} vs decorrelated {drift[True]:.4f}: expected ≥ 2×"


def test12_callback_sees_the_maps_after_each_step(np_rng):
    """Progress.params after iteration k are the maps after k optimiser steps: iteration 0 is
    the start (loss None), after the last iteration they equal the fit's result."""
    truth = cube_truth(np_rng)
    seen, iterations, losses = [], [], []

    def watch(progress):
        seen.append(np.array(progress.params["environment"]))
        iterations.append(progress.iteration)
        losses.append(progress.loss)
    result = fit(mirror_scene(truth), [mirror_target(truth)], iterations=3, lr=0.1, init=0.5,
                 jitter=False, callback=watch)
    final = np.array(result.params["environment"])
    assert iterations == [0, 1, 2, 3]
    assert losses[0] is None and all(loss is not None for loss in losses[1:])
    # exp(log 0.5) in float32: the start is the initial map to rounding
    np.testing.assert_allclose(seen[0], 0.5, rtol=1e-6)
    # the same float32 values, read through the same exp(θ) (log parameterisation)
    np.testing.assert_allclose(seen[-1], final, rtol=1e-6)
    assert not np.allclose(seen[1], 0.5), "after one step the map must have moved"


def test13_fit_changes_only_the_fitted_map(np_rng):
    """The fit renders copies of the scene (Scene.replace): another map (a height map on the
    sphere) keeps its very tensor, not grad-tracked, the scene keeps its light list although a
    target brings its own lights, and texel_coverage leaves the scene as it was; only the
    fitted map receives the result."""
    truth = cube_truth(np_rng)
    scene = mirror_scene(truth)
    scene.objects[0].bump = HeightMap(np.zeros((4, 8), np.float32), scale=0.1)
    environment, heights, lights = scene.environment, scene.objects[0].bump.data, scene.lights
    before = environment.data
    seen = texel_coverage(scene, spp=1)
    assert seen.any() and scene.environment.data is before, "texel_coverage changed the scene"
    own_lights = [Light("point", position=(1.0, 1.0, 1.0), intensity=(1, 1, 1))]
    result = fit(scene, [Target(mirror_target(truth), camera=0, lights=own_lights)],
                 iterations=2, lr=0.05, init=0.5, jitter=False)
    assert scene.objects[0].bump.data is heights and not dr.grad_enabled(heights)
    assert scene.lights is lights and scene.lights == [], scene.lights
    assert scene.environment is environment
    np.testing.assert_array_equal(np.array(environment.data),
                                  np.array(result.params["environment"]))
    assert not np.allclose(np.array(environment.data), np.array(before)), "the map did not move"


# ------------------------------------------------------------------------------------------
#  The light techniques of a fitted environment (diffenv.fit.light_tables)
# ------------------------------------------------------------------------------------------

GLOSSY = {"camera": {"origin": [0, 0, 4], "fov": 40, "width": 24, "height": 24},
          "objects": [{"shape": "sphere", "material": "rough_mirror", "alpha": 0.2}]}


def glossy_scene(truth):
    scene = scene_from_dict(GLOSSY)
    scene.environment = LatLongMap(truth)
    return scene


def glossy_truth():
    """An 8×16 sky whose one bright texel is a bright set (the estimator samples it)."""
    sky = np.full((8, 16, 3), 0.5, np.float32)
    sky[2, 5] = 400.0
    return sky


def test12_fitted_environments_renew_their_light_tables_every_refresh(monkeypatch, tmp_path):
    """The bright set is built from a snapshot of the fitted map every REFRESH iterations
    (not on every iteration), and a resume from the middle of a window renders with the
    snapshot the uninterrupted fit held: the same fit."""
    import diffenv.fit.light_tables as light_tables
    from diffenv.sampling import bright as bright_module
    from diffenv.sampling.cache import clear_sampler_cache
    monkeypatch.setattr(light_tables, "REFRESH", 5)
    built = []
    original = bright_module.BrightSampler.__init__

    def counting(self, env, *args, **kwargs):
        built.append(dr.grad_enabled(env.data))
        original(self, env, *args, **kwargs)
    monkeypatch.setattr(bright_module.BrightSampler, "__init__", counting)
    truth = glossy_truth()
    target = [Target(np.array(render(glossy_scene(truth), spp=64, seed=9)), camera=0)]
    built.clear()
    clear_sampler_cache()
    # from a perturbed truth: the map has a bright set from the start, which every step moves
    start = truth * np.random.default_rng(4).uniform(0.5, 1.5, truth.shape).astype(np.float32)
    settings = dict(iterations=12, lr=0.05, init="scene", spp=2, levels=1, log_interval=4)
    straight = fit(glossy_scene(start), target, **settings)
    # the set-up's coverage probes render the grad-enabled map (built == True); then the
    # iterations build at 0, 5 and 10, each from a detached snapshot
    first = built.index(False)
    assert all(built[:first]) and built[first:] == [False, False, False], built

    def stop_at_seven(progress):
        if progress.iteration == 7:
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        fit(glossy_scene(start), target, output_dir=tmp_path, callback=stop_at_seven,
            checkpoint_interval=1, **settings)
    clear_sampler_cache()
    resumed = fit(glossy_scene(start), target, output_dir=tmp_path, resume=True, **settings)
    a, b = np.array(straight.params["environment"]), np.array(resumed.params["environment"])
    # as in test03 (atomic scatter order across threads changes the last bits); a snapshot
    # taken at the resume instead (iteration 7) changes the samples: differences of order
    # the Adam step (lr 0.05 in log)
    assert np.allclose(a, b, rtol=1e-5, atol=0), f"max difference {np.abs(a - b).max()}"
    assert np.allclose(straight.losses, resumed.losses, rtol=1e-5, atol=0)
    from diffenv.render.sampled import light_tables_from
    with pytest.raises(TypeError, match="environment must be an EnvironmentMap or None, got "
                                        "ndarray"):
        with light_tables_from(truth):
            pass


def test13_the_fit_reports_the_moving_average_of_its_iterates(np_rng):
    """Within one level the iterates do not depend on the average (it never feeds back), so
    the reported maps of ``average=β`` are the recurrence ā ← β_u ā + (1 − β_u) θ_u,
    β_u = min(β, (1 + u)/(10 + u)), over the iterates a fit without it reports (in θ: log
    radiance)."""
    truth = cube_truth(np_rng)
    target = [Target(mirror_target(truth), camera=0)]
    settings = dict(iterations=30, lr=0.05, init=0.5, spp=2, levels=1, log_interval=10)

    def reported(average):
        rows = []
        fit(mirror_scene(truth), target, average=average, **settings,
            callback=lambda p: rows.append(np.log(np.array(p.params["environment"]))))
        return rows
    iterates, averaged = reported(None), reported(0.9)
    expected = iterates[0].copy()                 # the start (iteration 0)
    for u, theta in enumerate(iterates[1:]):
        beta = min(0.9, (1 + u) / (10 + u))
        expected = beta * expected + (1 - beta) * theta
        # float32 recurrences in two orders: ~1e-6 relative; one Adam step is 0.05 in θ
        assert np.allclose(averaged[u + 1], expected, rtol=0, atol=1e-5), u
    assert np.abs(iterates[-1] - averaged[-1]).max() > 1e-3     # the average is not the iterate
    with pytest.raises(ValueError, match="average must be"):
        fit(mirror_scene(truth), target, average=1.0, iterations=1)


def test14_the_average_is_evaluated_with_each_step(np_rng):
    """Reading the reported map costs the same kernel after 5 steps as after 25: the average
    is evaluated with every step (a lazy one would chain each step's update onto the last,
    and the read would replay them all)."""
    truth = cube_truth(np_rng)
    target = [Target(mirror_target(truth), camera=0)]
    operations = {}

    def read(progress):
        if progress.iteration in (5, 25):
            dr.kernel_history()                          # clears what came before
            np.array(progress.params["environment"])
            operations[progress.iteration] = sum(k.get("operation_count", 0)
                                                 for k in dr.kernel_history())
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        fit(mirror_scene(truth), target, iterations=25, lr=0.05, init=0.5, spp=1, levels=1,
            callback=read)
    assert operations[5] > 0 and operations[25] == operations[5], operations


def test15_targets_relative_smoothness_is_the_same_fit_at_any_brightness(np_rng):
    """With smoothness_scale="targets" a fit of k·y from k·x₀ is k times the fit of y from x₀
    (log radiance: the same steps, θ shifted by log k; Adam does not see the loss's k²), for
    L2 and L1; with the absolute weight the TV term is k² (L2) or k (L1) times weaker against
    the data at k = 10 and the fits differ. Deterministic rays (jitter=False), one level.
    Tolerances: the median texel agrees to float32 rounding (1e-5; the absolute weights
    differ by > 1e-3 there); every texel to 1e-2, since log k's rounding in θ and in TV's
    differences reaches a few texels whose L2 gradient is nearly zero, whose Adam steps it
    then decides (6 of 162 beyond 1e-3, at most 4.5e-3, measured)."""
    truth = cube_truth(np_rng)
    k = 10.0
    for loss in ("l2", "l1"):
        fits = {}
        for scale in ("targets", "absolute"):
            for factor in (1.0, k):
                result = fit(mirror_scene(truth), [Target(mirror_target(truth) * factor)],
                             iterations=8, lr=0.05, loss=loss, init=0.5 * factor, levels=1,
                             smoothness=("tv", 0.05), smoothness_scale=scale, jitter=False,
                             comparison=False)
                fits[scale, factor] = np.asarray(result.params["environment"]) / factor
        same = np.abs(fits["targets", k] / fits["targets", 1.0] - 1)
        apart = np.abs(fits["absolute", k] / fits["absolute", 1.0] - 1)
        assert np.median(same) < 1e-5 and same.max() < 1e-2, (loss, np.median(same), same.max())
        assert np.median(apart) > 1e-3, (loss, np.median(apart))
    with pytest.raises(ValueError, match="smoothness_scale must be one of"):
        fit(mirror_scene(truth), [Target(mirror_target(truth))], iterations=1,
            smoothness_scale="relative")
    with pytest.raises(ValueError, match="smoothness_scale='targets' needs targets that are not"):
        fit(mirror_scene(truth), [Target(np.zeros_like(mirror_target(truth)))], iterations=1,
            smoothness=("tv", 0.05), smoothness_scale="targets")
