"""init="targets" for height maps (photometric stereo, diffenv.fit.photometric), and the
coarse-to-fine levels keeping an informative start's detail (diffenv.fit.stage)."""

import numpy as np
import pytest

import diffenv  # noqa: F401  (sets the variant)
from diffenv.fit import Target, fit
from diffenv.fit.photometric import photometric_heights, photometric_slopes
from diffenv.fit.targets import build_views
from diffenv.render import render
from diffenv.scene_parts import Light
from diffenv.scene_toml import scene_from_dict
from diffenv.shading.bump import HeightMap

HEIGHT, WIDTH = 16, 32
SCALE = 0.02


def smooth_heights() -> np.ndarray:
    """A band-limited periodic height field (data units) on the map's texel centres."""
    u = (np.arange(WIDTH) + 0.5) / WIDTH
    v = (np.arange(HEIGHT) + 0.5) / HEIGHT
    uu, vv = np.meshgrid(u, v)
    return (np.sin(2 * np.pi * 2 * uu) * np.cos(2 * np.pi * vv)
            + 0.5 * np.cos(2 * np.pi * (uu + 2 * vv))).astype(np.float32)[..., None]


def lit_sphere(material=None, size=96):
    scene = scene_from_dict({
        "camera": {"origin": [0, 0, 4], "fov": 35, "width": size, "height": size},
        "objects": [{"shape": "sphere", "rotate": [-90, 0, 0],
                     **(material or {"material": "diffuse", "color": [0.7, 0.5, 0.3]}),
                     "bump": {"pattern": "bumps"}}]})
    scene.objects[0].bump = HeightMap(np.zeros((HEIGHT, WIDTH, 1), np.float32), scale=SCALE)
    return scene


def light_sets(count=6):
    """One point light per target, on a ring 45° above the view axis (as the peer study)."""
    sets = []
    for k in range(count):
        phi = 2 * np.pi * k / count
        position = 3.0 * np.array([np.cos(phi) * np.sin(np.pi / 4),
                                   np.sin(phi) * np.sin(np.pi / 4), np.cos(np.pi / 4)])
        sets.append([Light("point", position=tuple(position), intensity=(9.0, 9.0, 9.0))])
    return sets


def truth_targets(scene, lights: int):
    """(truth, targets): :func:`smooth_heights` on object 0 of ``scene`` and its noise-free
    targets (pixel centres) under :func:`light_sets`; the object is left flat."""
    truth = smooth_heights()
    scene.objects[0].bump = HeightMap(truth, scale=SCALE)
    targets = [Target(np.array(render(scene.replace(lights=each), jitter=False)), camera=0,
                      lights=each) for each in light_sets(lights)]
    scene.objects[0].bump = HeightMap(np.zeros_like(truth), scale=SCALE)
    return truth, targets


def smooth_targets(size: int, lights: int):
    """(scene, truth, targets) of :func:`truth_targets` for a lit sphere."""
    scene = lit_sphere(size=size)
    return (scene,) + truth_targets(scene, lights)


def slope_errors(scene, truth, targets):
    """Photometric stereo's slopes on ``targets`` against the truth's cell slopes: (solved
    cells, the true slopes (x, y), and per axis the mean |error| over the solved cells as a
    share of the true slopes' mean size there)."""
    views = build_views("test", scene, targets, "l2")
    d_u, d_v, solved = photometric_slopes(scene, "objects.0.bump", views)
    true_x, true_y = cell_slopes(truth)
    errors = tuple(np.abs(fitted - true)[solved].mean() / np.abs(true[solved]).mean()
                   for fitted, true in ((d_u / (WIDTH * SCALE), true_x),
                                        (d_v / (HEIGHT * SCALE), true_y)))
    return solved, (true_x, true_y), views, errors


def cell_slopes(heights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mean bilinear derivative of a periodic height map over each cell between texel
    centres (cell (j, i): texels (j, i) … (j + 1, i + 1)), per texel step."""
    h = heights[..., 0]
    dx = np.roll(h, -1, axis=1) - h
    dy = np.roll(h, -1, axis=0) - h
    return 0.5 * (dx + np.roll(dx, -1, axis=0)), 0.5 * (dy + np.roll(dy, -1, axis=1))


def test01_recovers_a_smooth_height_map():
    """Noise-free diffenv targets (pixel centres) of a sphere with smooth bumps under six
    lights: the solved cells' slopes match the truth's cell-mean bilinear derivatives, and
    the integrated heights' slopes there are close to the truth's, far closer than a flat
    start's."""
    scene, truth, targets = smooth_targets(size=96, lights=6)
    solved, (true_x, true_y), views, errors = slope_errors(scene, truth, targets)
    # the camera sees the front hemisphere; pixels with a light near their horizon and
    # silhouette pixels are left out: 28 % of the cells are solved
    assert solved.mean() > 0.2, solved.mean()
    # what is left: the first-order model (0.2 % for these ~3° tilts) and the pooling of
    # pixel-centre samples whose bilinear derivatives vary across the cell (measured 6.5 %
    # and 3.4 % of the slopes' mean size); slopes that ignore the data are off by 100 %
    assert max(errors) < 0.15, errors
    start = photometric_heights(scene, "objects.0.bump", views)
    assert start.shape == truth.shape and start.dtype == np.float32
    assert abs(float(start.mean())) < 1e-5          # heights up to a constant: mean 0
    fitted_x, fitted_y = cell_slopes(start)
    error = (np.abs(fitted_x - true_x) + np.abs(fitted_y - true_y))[solved].mean()
    size = (np.abs(true_x) + np.abs(true_y))[solved].mean()
    # the integration couples the cells (measured 4 % of the slopes' size); a flat start's
    # error is 100 %
    assert error < 0.15 * size, (error, size)


def test02_a_fit_from_the_photometric_start_begins_lower():
    """fit(init="targets") starts from photometric stereo: on noise-free targets (pixel
    centres, and a fit without jitter) its first loss is far below a flat start's."""
    scene, truth, targets = smooth_targets(size=64, lights=4)
    losses = {}
    for init in ("targets", 0.0):
        scene.objects[0].bump = HeightMap(np.zeros_like(truth), scale=SCALE)
        losses[init] = fit(scene, targets, params=["objects.0.bump"], iterations=1, init=init,
                           levels=1, jitter=False, comparison=False).losses[0]
    # measured 0.37 of the flat start's loss: what is left is where photometric stereo has
    # no solution (pixels with a light near their horizon, the limb: filled by the
    # membrane), and the first-order model; a start that ignores the data scores ~1
    assert losses["targets"] < 0.6 * losses[0.0], losses


@pytest.mark.parametrize("material, match", [
    ({"material": "diffuse", "lit_by": "environment"}, "diffuse object lit only by lights"),
    ({"material": "phong"}, "diffuse object lit only by lights"),
])
def test03_refuses_what_it_cannot_invert(material, match):
    scene = lit_sphere(material, size=16)
    scene.environment = None
    views = build_views("test", scene, [Target(np.zeros((16, 16, 3), np.float32), camera=0,
                                               lights=light_sets(1)[0])], "l2")
    with pytest.raises(ValueError, match=match):
        photometric_heights(scene, "objects.0.bump", views)
    with pytest.raises(ValueError, match="bump map parameter"):
        photometric_heights(scene, "environment", views)


def test04_levels_keep_the_detail_of_the_start():
    """A two-level fit that cannot move (lr 1e-9, no prior) ends where it started: the fine
    level starts from the coarse level's θ plus the detail of the init the coarse grid could
    not hold, not from the blurred coarse start alone."""
    scene = lit_sphere(size=32)
    start = np.random.default_rng(4).normal(0, 1, (HEIGHT, WIDTH, 1)).astype(np.float32)
    target = np.array(render(scene.replace(lights=light_sets(1)[0])))
    result = fit(scene, [Target(target, camera=0, lights=light_sets(1)[0])],
                 params=["objects.0.bump"], iterations=4, levels=2, lr=1e-9, init=start,
                 coverage_prior=None, comparison=False)
    fitted = np.array(result.params["objects.0.bump"]).reshape(start.shape)
    # float32 resampling round trip of values ~1: 1e-5; the blurred start is ~0.5 away
    np.testing.assert_allclose(fitted, start, atol=1e-4)


def test05_a_coarse_level_renders_the_map_the_fit_returns():
    """From the true heights, the first (coarse) level of a two-level fit renders the true map
    (its upsampled θ plus the start's detail), so its first loss on noise-free targets is that
    of the truth, ~0 (a coarse grid on its own would render the truth blurred)."""
    scene, truth, targets = smooth_targets(size=32, lights=3)
    losses = {}
    for init in ("truth", "flat"):
        start = truth if init == "truth" else np.zeros_like(truth)
        losses[init] = fit(scene, targets, params=["objects.0.bump"], iterations=2, levels=2,
                           init=start, jitter=False, coverage_prior=None,
                           comparison=False).losses[0]
    # float32 renders of the same map: ~1e-12; the flat start's loss ~1e-5
    assert losses["truth"] < 1e-6 * losses["flat"], losses


def test06_a_plane_too():
    """A planar object, whose hits carry one broadcast normal for all pixels: the same
    recovery as on the sphere (noise-free diffenv targets, six lights)."""
    scene = scene_from_dict({
        "camera": {"origin": [0, 0, 3.5], "fov": 40, "width": 96, "height": 96},
        "objects": [{"shape": "rectangle", "material": "diffuse", "color": [0.6, 0.6, 0.6],
                     "bump": {"pattern": "bumps"}}]})
    truth, targets = truth_targets(scene, lights=6)
    solved, (true_x, true_y), views, errors = slope_errors(scene, truth, targets)
    # the quad fills most of the view: measured 97 % of the cells solved
    assert solved.mean() > 0.9, solved.mean()
    # measured 2.2 % and 2.3 % of the slopes' mean size (first-order model, pooling); a
    # start that ignores the data is off by 100 %
    assert max(errors) < 0.1, errors
    fitted_x, fitted_y = cell_slopes(photometric_heights(scene, "objects.0.bump", views))
    error = (np.abs(fitted_x - true_x) + np.abs(fitted_y - true_y))[solved].mean()
    size = (np.abs(true_x) + np.abs(true_y))[solved].mean()
    # measured 1.6 %
    assert error < 0.1 * size, (error, size)
