"""fit()'s ``fixed`` texels and ``init="sun"`` (diffenv/fit/sun.py)."""

import json
import math

import numpy as np
import pytest

import diffenv  # noqa: F401  (sets the variant)
from diffenv.fit import fit
from diffenv.fit.sun import sun_direction
from diffenv.fit.targets import build_views
from diffenv.maps import LatLongMap
from diffenv.render import render
from diffenv.scene_toml import scene_from_dict

CAMERA = {"origin": [0, 0, 4], "fov": 40, "width": 24, "height": 24}
#: The sun of the glossy tests: towards the camera's side, so its highlight is on the sphere.
SUN = np.array([0.3, 0.45, 0.84]) / np.linalg.norm([0.3, 0.45, 0.84])
SKY, SUN_RADIANCE = 0.5, 2000.0


def sphere_scene(material: str, **extra) -> "diffenv.Scene":
    return scene_from_dict({"camera": CAMERA,
                            "objects": [{"shape": "sphere", "material": material, **extra}]})


def sunny_sky(rows: int = 16):
    """A flat lat-long sky with one bright texel, the one nearest :data:`SUN`; its index."""
    sky = np.full((rows, 2 * rows, 3), SKY, np.float32)
    index = np.unravel_index(np.argmax(LatLongMap(sky).texel_directions() @ SUN), sky.shape[:2])
    sky[index] = SUN_RADIANCE
    return sky, index


def targets_of(scene, truth, spp: int = 64):
    scene.environment = LatLongMap(truth)
    return [np.asarray(render(scene, spp=spp, seed=5))]


def test01_fixed_texels_hold_their_start_exactly():
    """A mirror fit with half its texels fixed: those keep the start value to float32's
    rounding of exp(log x) (1e-6 relative), with and without the coverage prior (the mirror's
    default), while the free texels the view sees move by far more (> 1e-2)."""
    scene = sphere_scene("mirror")
    truth = np.random.default_rng(3).uniform(0.2, 1.0, (8, 16, 3)).astype(np.float32)
    images = targets_of(scene, truth)
    fixed = np.zeros((8, 16), bool)
    fixed[:, :8] = True
    for prior in ("auto", None):
        scene.environment = LatLongMap(np.full((8, 16, 3), 0.5, np.float32))
        result = fit(scene, images, iterations=20, lr=0.1, init=0.5, levels=1, fixed=fixed,
                     coverage_prior=prior, seed=2)
        value = np.asarray(result.params["environment"].numpy()).reshape(8, 16, 3)
        np.testing.assert_allclose(value[fixed], 0.5, rtol=1e-6)
        assert np.max(np.abs(value[~fixed] - 0.5)) > 1e-2


def test02_fixed_is_checked():
    scene = sphere_scene("mirror")
    images = targets_of(scene, np.full((8, 16, 3), 0.7, np.float32), spp=4)
    cases = [(np.zeros((8, 15), bool), ValueError, "fixed for 'environment' has shape"),
             (np.zeros((8, 16, 3), bool) | (np.arange(3) == 0), ValueError, "held whole"),
             (np.array([["a"] * 16] * 8), TypeError, "booleans or numbers"),
             ({"objects.0.bump": np.zeros((8, 16), bool)}, ValueError, "unknown parameter")]
    for fixed, error, text in cases:
        with pytest.raises(error, match=text):
            fit(scene, images, iterations=1, init=0.5, levels=1, fixed=fixed)
    with pytest.raises(ValueError, match="need one resolution level"):
        fit(scene, images, iterations=4, init=0.5, levels=2, fixed=np.zeros((8, 16), bool))
    # a mask with channels, all agreeing, is the same as one without
    result = fit(scene, images, iterations=2, init=0.5, levels=1,
                 fixed=np.ones((8, 16, 3), np.float32))
    np.testing.assert_allclose(result.params["environment"].numpy(), 0.5, rtol=1e-6)


def test03_sun_direction_from_a_glossy_highlight():
    """The sun's direction from the back-projection through a mirror of the same sphere lies
    within one texel spacing (11.25° on a 16-row map) of the bright texel, where a wrong
    frame or a reflected direction the wrong way round is tens of degrees off."""
    scene = sphere_scene("rough_mirror", alpha=0.2)
    truth, index = sunny_sky()
    images = targets_of(scene, truth)
    direction, projected = sun_direction(scene, "environment", build_views(
        "test", scene, images, "l2"), spp=4)
    texel = LatLongMap(truth).texel_directions()[index]
    angle = math.degrees(math.acos(np.clip(direction @ texel, -1, 1)))
    assert angle < 180 / 16, angle
    assert projected.shape == truth.shape


def test04_init_sun_starts_from_the_sun_in_its_cap():
    """fit(init="sun")'s start (the callback at iteration 0): every texel but those of one cap
    is the one sky level (the targets' median pixel, within 20 % of the flat sky), the cap
    lies around the bright texel (all its texels within 45°: the cap's radius on a 16-row map
    is 2.5 spacings of ≤ 11.25°, the direction within a spacing; a cap elsewhere fails), and
    the cap's power is within 30 % of the bright texel's (150 iterations from a level ~4000×
    too dark; the lobe spreads the power over cap texels the data can hardly tell apart)."""
    scene = sphere_scene("rough_mirror", alpha=0.2)
    truth, index = sunny_sky()
    images = targets_of(scene, truth)
    starts = []
    fit(scene, images, iterations=1, init="sun", smoothness=None, levels=1,
        callback=lambda p: starts.append(np.asarray(p.params["environment"].numpy()))
        if p.iteration == 0 else None)
    start = starts[0].reshape(truth.shape)
    level = np.median(images[0].reshape(-1, 3), axis=0)
    np.testing.assert_allclose(level, SKY, rtol=0.2)
    moved = np.any(np.abs(start - level) > 1e-6 * level, axis=-1)
    directions = LatLongMap(truth).texel_directions()
    assert moved[index] and 1 < moved.sum() < moved.size // 4
    assert np.all(directions[moved] @ directions[index] > math.cos(math.radians(45)))
    # power ∝ radiance × solid angle; a lat-long texel's solid angle ∝ sin θ of its row
    rows = truth.shape[0]
    weight = np.sin((np.arange(rows) + 0.5) * math.pi / rows)[:, None, None]
    power = ((start - level) * weight)[moved].sum()
    true_power = ((truth - SKY) * weight)[index].sum()
    assert abs(power / true_power - 1) < 0.3, power / true_power


def test05_init_sun_is_refused_where_it_means_nothing():
    scene = sphere_scene("diffuse", lit_by="environment")
    images = targets_of(scene, np.full((8, 16, 3), 0.7, np.float32), spp=4)
    with pytest.raises(ValueError, match="mirror or rough_mirror objects"):
        fit(scene, images, iterations=1, init="sun")
    bumped = scene_from_dict({"camera": CAMERA, "objects": [{
        "shape": "sphere", "material": "diffuse", "lit_by": "environment",
        "bump": {"pattern": "dimples", "resolution": 8, "scale": 0.01}}]})
    bumped.environment = LatLongMap(np.full((8, 16, 3), 0.7, np.float32))
    with pytest.raises(ValueError, match="init 'sun' .* is for environment maps"):
        fit(bumped, [np.asarray(render(bumped, spp=4))], params=["objects.0.bump"],
            iterations=1, init="sun")


def test06_command_line_init_sun(tmp_path, capsys):
    """`diffenv fit --init sun` runs the sun's phase and the fit from it (exit 0): the fitted
    map holds the seed sky's sun (its brightest texel > 100× its median; a flat start moved
    by 2 iterations at lr 0.05 stays within e^0.1 of flat)."""
    from pathlib import Path
    from diffenv.cli import main
    from diffenv.io import write_image
    from diffenv.scene_toml import load_scene
    path = Path(__file__).resolve().parent.parent / "scenes" / "glossy_sphere_a02.toml"
    scene = load_scene(path)
    scene.cameras[0].width = scene.cameras[0].height = 48
    target = tmp_path / "t.exr"
    write_image(target, np.asarray(render(scene, spp=16)))
    status = main(["fit", str(path), "--targets", str(target), "--width", "48", "--height",
                   "48", "--iterations", "2", "--levels", "1", "--no-progress", "--init", "sun",
                   "--smoothness", "tv:0.03", "-o", str(tmp_path / "sun")])
    assert status == 0, capsys.readouterr().err
    fitted = np.load(tmp_path / "sun" / "environment.npy")
    assert fitted.max() > 100 * np.median(fitted), (fitted.max(), np.median(fitted))


def test07_auto_smoothness_after_a_sun_start_ignores_the_highlight(tmp_path):
    """With init "sun", "auto" TV (wide lobes) weighs WIDE_LOBE_TV × the data term of a black
    render of the targets clipped to their median pixel (recorded in the fit's fingerprint),
    not of the targets, whose mean square is the highlight's (> 10× more here): under the
    "auto" loss (relative MSE there) and under an explicit L2."""
    from diffenv.fit.auto import WIDE_LOBE_TV
    from diffenv.fit.loss import RELATIVE_EPSILON
    scene = sphere_scene("rough_mirror", alpha=0.2)
    truth, _ = sunny_sky()
    images = targets_of(scene, truth)
    image = images[0].reshape(-1, 3)
    clipped = np.minimum(image, np.median(image, axis=0))
    black_terms = {"auto": np.mean(np.square(clipped) / (np.square(clipped) + RELATIVE_EPSILON)),
                   "l2": np.mean(np.square(clipped))}
    for loss, black in black_terms.items():
        out = tmp_path / loss
        fit(scene, images, iterations=1, init="sun", levels=1, loss=loss, output_dir=out,
            comparison=False)
        record = json.loads((out / "metadata.json").read_text())["diffenv_fit"]
        expected = WIDE_LOBE_TV * float(black)
        assert record["smoothness"][0] == ["tv", pytest.approx(expected, rel=1e-4)], loss
    assert np.mean(np.square(image)) > 10 * np.mean(np.square(clipped))


def test09_auto_loss_is_relative_only_behind_wide_lobes_from_a_sun_start(tmp_path):
    """loss="auto" (the default) resolves to the relative MSE behind a rough conductor of
    α ≥ 0.1 fitted from init "sun", and to L2 from any other start, behind a mirror, or behind
    a narrow lobe (the fit's fingerprint records the loss it used); an explicit loss is kept
    and a bad one is refused naming the choices."""
    truth, _ = sunny_sky()
    cases = [("rough_mirror", dict(alpha=0.2), "sun", "relative"),
             ("rough_mirror", dict(alpha=0.2), 0.5, "l2"),
             ("rough_mirror", dict(alpha=0.05), "sun", "l2"),
             ("mirror", {}, "sun", "l2")]
    for index, (material, extra, init, expected) in enumerate(cases):
        scene = sphere_scene(material, **extra)
        images = targets_of(scene, truth, spp=16)
        out = tmp_path / str(index)
        fit(scene, images, iterations=1, init=init, levels=1, output_dir=out,
            comparison=False)
        record = json.loads((out / "metadata.json").read_text())["diffenv_fit"]
        assert record["loss"] == expected, (material, extra, init, record["loss"])
    scene = sphere_scene("rough_mirror", alpha=0.2)
    scene.environment = LatLongMap(truth)
    out = tmp_path / "explicit"
    fit(scene, images, iterations=1, init="sun", levels=1, loss="l1", output_dir=out,
        comparison=False)
    assert json.loads((out / "metadata.json").read_text())["diffenv_fit"]["loss"] == "l1"
    with pytest.raises(ValueError, match="loss.*'auto'.*'relative'"):
        fit(scene, images, iterations=1, loss="huber")


def test08_a_fit_from_a_sun_start_resumes(tmp_path):
    """A fit from init "sun" interrupted at iteration 3 resumes and ends where the
    uninterrupted fit does (1e-3 relative: the start is recomputed on a resume, a fit of its
    own whose multi-threaded float32 scatter-adds may differ by a few ulp per step; a start
    or a fit that diverged is off by far more). The fingerprint records the start by its
    name, not by a hash of those bits, so a resume is not refused over them."""
    scene = sphere_scene("rough_mirror", alpha=0.2)
    truth, _ = sunny_sky()
    images = targets_of(scene, truth)
    settings = dict(init="sun", levels=1, iterations=6, comparison=False, seed=4)
    whole = fit(scene, images, **settings).params["environment"].numpy()
    out = tmp_path / "fit"

    def stop_at_three(progress):
        if progress.iteration == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        fit(scene, images, output_dir=out, callback=stop_at_three, **settings)
    resumed = fit(scene, images, output_dir=out, resume=True, **settings)
    assert resumed.resumed_from == 3
    record = json.loads((out / "metadata.json").read_text())["diffenv_fit"]
    assert record["initial"] == ["sun"], record["initial"]
    np.testing.assert_allclose(resumed.params["environment"].numpy(), whole, rtol=1e-3)


def test10_auto_loss_keeps_the_sky_far_from_the_sun_better_than_l2():
    """Behind a GGX α 0.2 sphere under a one-texel sun, from init "sun", the "auto" loss (the
    relative MSE) brings the sky farther than 35° from the sun closer to the truth than the
    start was (RMS 0.176 against 0.206 measured: below 0.95×) and than L2 does (0.239 with
    seeds 1 and 2, past the start: L2's gradient carries the highlight's noise into the
    texels under it, docs/conventions.md §11; below 0.85× asked, 0.74× measured)."""
    cameras = [{"origin": o, "fov": 40, "width": 32, "height": 32}
               for o in ([0, 0, 4], [4, 0, 0.5], [-2.5, 1.5, 2.5])]
    scene = scene_from_dict({"cameras": cameras, "objects": [
        {"shape": "sphere", "material": "rough_mirror", "alpha": 0.2}]})
    rows = 16
    directions = LatLongMap(np.zeros((rows, 2 * rows, 3), np.float32)).texel_directions()
    truth = ((0.2 + 0.6 * np.clip(directions[..., 1], 0, 1))[..., None]
             * np.array([0.6, 0.8, 1.0])).astype(np.float32)    # a sky brighter upwards
    truth[np.unravel_index(np.argmax(directions @ SUN), truth.shape[:2])] = SUN_RADIANCE
    far = directions @ SUN < math.cos(math.radians(35))
    scene.environment = LatLongMap(truth)
    images = [np.asarray(render(scene, spp=256, seed=5, camera=c)) for c in range(3)]
    errors, starts = {}, []
    for loss in ("l2", "auto"):
        scene.environment = LatLongMap(np.full_like(truth, SKY))
        result = fit(scene, images, iterations=120, init="sun", loss=loss, seed=1,
                     comparison=False, callback=lambda p: starts.append(np.asarray(
                         p.params["environment"].numpy())) if p.iteration == 0 else None)
        value = np.asarray(result.params["environment"].numpy()).reshape(truth.shape)
        errors[loss] = float(np.sqrt(np.mean(np.square(value[far] - truth[far]))))
    start = starts[0].reshape(truth.shape)
    start_error = float(np.sqrt(np.mean(np.square(start[far] - truth[far]))))
    assert errors["auto"] < 0.95 * start_error, (errors, start_error)
    assert errors["auto"] < 0.85 * errors["l2"], (errors, start_error)
