"""fit()'s "auto" prior and smoothness (diffenv.fit.auto): chosen by what the views see."""

import json
from pathlib import Path

import numpy as np
import pytest

import diffenv  # noqa: F401  (sets the variant)
from diffenv.fit import DEFAULT_COVERAGE_PRIOR, Target, fit
from diffenv.fit.auto import WIDE_LOBE_TV, coverage_prior_for, smoothness_for, wide_lobes
from diffenv.maps import LatLongMap
from diffenv.render import render
from diffenv.scene_toml import scene_from_dict

#: Tolerances of test02 (its docstring).
SAME, APART = 1e-6, 1e-3
CAMERA = {"origin": [0, 0, 4], "fov": 40, "width": 12, "height": 12}


def sphere(material: str, alpha=None, bump: bool = False) -> dict:
    entry = {"shape": "sphere", "material": material}
    if alpha is not None:
        entry["alpha"] = alpha
    if bump:
        entry["bump"] = {"pattern": "dimples", "resolution": 8, "scale": 0.01}
    return entry


def scene_of(*objects):
    scene = scene_from_dict({"camera": CAMERA, "objects": list(objects)})
    sky = np.full((4, 8, 3), 0.5, np.float32)
    sky[:2] = 0.9                       # a horizon step for TV to hold
    scene.environment = LatLongMap(sky)
    return scene


def test01_wide_lobes_only_behind_rough_conductors_of_alpha_from_0_1():
    """TV without the prior is chosen only when the environment alone is fitted and every
    object is a rough_mirror of alpha >= 0.1; a mirror, a narrow lobe, a diffuse neighbour,
    another fitted map keep the prior (fit() checks the names before); a numpy alpha counts,
    a malformed one is left to the renderer to refuse (not wide)."""
    glossy = scene_of(sphere("rough_mirror", 0.2))
    env = ["environment"]
    assert wide_lobes(glossy, env)
    assert wide_lobes(scene_of(sphere("rough_mirror", 0.1)), env)
    assert not wide_lobes(scene_of(sphere("rough_mirror", 0.05)), env)
    assert not wide_lobes(scene_of(sphere("mirror")), env)
    assert not wide_lobes(scene_of(sphere("rough_mirror", 0.5), sphere("diffuse")), env)
    bumped = scene_of(sphere("rough_mirror", 0.2, bump=True))
    assert wide_lobes(bumped, env)
    assert not wide_lobes(bumped, ["environment", "objects.0.bump"])
    # fit() checks the names first (params.check_names) and refuses what is not a name
    with pytest.raises(ValueError, match="params lists a parameter twice"):
        fit(glossy, [Target(np.zeros((12, 12, 3), np.float32))],
            params=["environment", "environment"], iterations=1)
    glossy.objects[0].material.alpha = np.float32(0.3)          # a numpy scalar counts
    assert wide_lobes(glossy, env)
    glossy.objects[0].material.alpha = "rough"                  # the renderer's to refuse
    assert not wide_lobes(glossy, env)
    # explicit values (None included) are kept; "auto" resolves
    assert coverage_prior_for(None, False) is None and coverage_prior_for(0.2, True) == 0.2
    assert coverage_prior_for("auto", True) is None
    assert coverage_prior_for("auto", False) == DEFAULT_COVERAGE_PRIOR
    assert smoothness_for(None, True, lambda: 1.0) is None
    assert smoothness_for("auto", False, lambda: 1 / 0) is None      # scale not evaluated
    assert smoothness_for("auto", True, lambda: 0.5) == {"environment": ("tv", WIDE_LOBE_TV
                                                                         * 0.5)}


def _fit(scene, target, output=None, **settings):
    result = fit(scene, [Target(target)], iterations=6, lr=0.05, init=0.5, levels=1, seed=3,
                 comparison=False, output_dir=output, **settings)
    return np.asarray(result.params["environment"])


def test02_auto_is_the_explicit_setting_it_names(tmp_path):
    """Behind a GGX alpha 0.2 sphere the defaults fit what TV 0.2 x the targets' L2 term
    without the prior fits, and the fingerprint records that weight (0.2 x the targets' mean
    square) and no prior; smoothness_scale="targets" does not scale the "auto" weight a second
    time. Behind a mirror the defaults are the prior at its rate without TV. Jittered samples
    (the prior is off without). "The same fit": within SAME, the run-to-run spread of the
    multi-threaded float32 scatter-adds (their order varies: a few ulp, 6e-8 measured); the
    alternatives (prior on or off, TV or none) differ by > APART (8e-3 to 8e-2 measured)."""
    glossy = scene_of(sphere("rough_mirror", 0.2))
    target = np.array(render(glossy, spp=4, seed=9))
    mean_square = float(np.mean(target.astype(np.float64) ** 2))
    auto = _fit(scene_of(sphere("rough_mirror", 0.2)), target, tmp_path / "auto")
    explicit = _fit(scene_of(sphere("rough_mirror", 0.2)), target,
                    smoothness=("tv", WIDE_LOBE_TV), smoothness_scale="targets",
                    coverage_prior=None)
    relative = _fit(scene_of(sphere("rough_mirror", 0.2)), target, smoothness_scale="targets")
    np.testing.assert_allclose(auto, explicit, rtol=0, atol=SAME)
    np.testing.assert_allclose(auto, relative, rtol=0, atol=SAME)
    record = json.loads((tmp_path / "auto" / "metadata.json").read_text())["diffenv_fit"]
    assert record["coverage_prior"] is None, record
    assert record["smoothness"][0][0] == "tv", record
    # the black render's L2 term in float32 against the float64 mean square here
    assert record["smoothness"][0][1] == pytest.approx(WIDE_LOBE_TV * mean_square,
                                                       rel=1e-5), record
    # the prior was off: with it on the fit differs
    prior = _fit(scene_of(sphere("rough_mirror", 0.2)), target,
                 smoothness=("tv", WIDE_LOBE_TV), smoothness_scale="targets",
                 coverage_prior=DEFAULT_COVERAGE_PRIOR)
    assert np.abs(prior - auto).max() > APART
    mirror = scene_of(sphere("mirror"))
    target = np.array(render(mirror, spp=4, seed=9))
    defaults = _fit(scene_of(sphere("mirror")), target)
    np.testing.assert_allclose(defaults, _fit(scene_of(sphere("mirror")), target,
                                              smoothness=None,
                                              coverage_prior=DEFAULT_COVERAGE_PRIOR),
                               rtol=0, atol=SAME)
    unpriored = _fit(scene_of(sphere("mirror")), target, smoothness=None, coverage_prior=None)
    assert np.abs(defaults - unpriored).max() > APART


def test03_auto_with_black_targets_adds_no_term():
    """Black targets behind a glossy sphere: the "auto" weight is 0 x the black term, so no
    TV term (and no error about a scale; an explicit smoothness_scale="targets" still
    refuses them)."""
    glossy = scene_of(sphere("rough_mirror", 0.2))
    black = np.zeros((12, 12, 3), np.float32)
    fitted = _fit(glossy, black)
    assert np.all(np.isfinite(fitted))
    with pytest.raises(ValueError, match="smoothness_scale='targets' needs targets"):
        _fit(scene_of(sphere("rough_mirror", 0.2)), black, smoothness=("tv", 0.1),
             smoothness_scale="targets")


def test04_command_line_auto_and_none(tmp_path, capsys):
    """`diffenv fit` defaults to "auto" for both (the glossy scene file's fit records TV and
    no prior); `--smoothness none --coverage-prior 0.5` restores the prior without TV; a bad
    --coverage-prior is refused naming the flag."""
    from diffenv.cli import main
    from diffenv.io import write_image
    scene = str(Path(__file__).resolve().parent.parent / "scenes" / "glossy_sphere_a02.toml")
    target = tmp_path / "t.exr"
    write_image(target, np.full((12, 12, 3), 0.5, np.float32))
    common = ["fit", scene, "--targets", str(target), "--width", "12", "--height", "12",
              "--iterations", "2", "--levels", "1", "--no-progress"]
    status = main(common + ["-o", str(tmp_path / "auto")])
    assert status == 0, capsys.readouterr().err
    record = json.loads((tmp_path / "auto" / "metadata.json").read_text())["diffenv_fit"]
    assert record["coverage_prior"] is None, record
    # 0.2 × the L2 term of a black render of a 0.5 target (0.25)
    assert record["smoothness"][0] == ["tv", pytest.approx(WIDE_LOBE_TV * 0.25, rel=1e-6)]
    status = main(common + ["--smoothness", "none", "--coverage-prior", "0.5",
                            "-o", str(tmp_path / "prior")])
    assert status == 0, capsys.readouterr().err
    record = json.loads((tmp_path / "prior" / "metadata.json").read_text())["diffenv_fit"]
    assert record["coverage_prior"] == 0.5 and record["smoothness"] == [None], record
    status = main(common + ["--coverage-prior", "strong", "-o", str(tmp_path / "bad")])
    err = capsys.readouterr().err
    assert status == 2 and "diffenv fit: --coverage-prior must be" in err, err
