"""The diffuse control variate (diffenv/sampling/control.py): its known mean is exact, and on
an environment it models it removes the variance without moving the estimate."""

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import diffenv  # noqa: F401  (sets the variant)
from diffenv import procedural
from diffenv.maps import LatLongMap
from diffenv.maps.convolution import cube_texel_centres, cube_texel_solid_angles
from diffenv.render import render
from diffenv.render import sampled
from diffenv.sampling.control import ShControl
from diffenv.scene import Camera, Material, Scene, SceneObject


def _normals():
    n = np.array([[0, 1, 0], [0, -1, 0], [1, 0, 0], [0.3, 0.5, -0.8], [-0.6, -0.2, 0.77],
                  [0.0, 0.05, 1.0]], np.float64)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def test_integral_is_the_models_hemispherical_integral():
    """(1/π)∫_{H(n)} L̃(ω)(n·ω) dω by a 6×512² quadrature of the model itself equals the
    closed form (the harmonics' cosine factors, the step's π(1 + n_y)/2) for normals up,
    down, on and near the horizon; for a sky with a sun cut off at its bright level."""
    env = procedural.bake(LatLongMap, (32, 64, 3), procedural.Sky())
    control = ShControl(env, cutoff=5.0)
    assert float(dr.max(control.step.x)[0]) > 0.1        # the sky's horizon is a real step
    directions, omega = cube_texel_centres(512), cube_texel_solid_angles(512)
    model = np.asarray(control.value(directions)).reshape(3, -1).T
    d = np.asarray(directions).reshape(3, -1).T
    w = np.asarray(omega)
    normals = _normals()
    exact = np.asarray(control.integral(mi.Vector3f(normals.T.astype(np.float32))))
    exact = exact.reshape(3, -1).T
    for k, n in enumerate(normals):
        quadrature = (model * (np.maximum(d @ n, 0) * w)[:, None]).sum(axis=0) / math.pi
        # a 512² grid integrates the cosine's kink and the step to ~1e-5 of the value;
        # float32 sums of 1.6e6 terms add ~1e-6
        np.testing.assert_allclose(exact[k], quadrature, rtol=2e-4, atol=1e-5)


def _sphere_under(env):
    camera = Camera(origin=(0.0, 0.0, 4.0), fov=30.0, width=16, height=16)
    material = Material("diffuse", color=(0.7, 0.6, 0.5), lit_by="environment")
    return Scene([camera], [SceneObject("sphere", material)], environment=env)


def test_control_variate_removes_what_it_models(monkeypatch):
    """Under an environment the model holds but for its baking (0.3 + 0.5·[y > 0] + 0.2·x on
    texels: the step is smeared over one texel row), the fit recovers it, the estimate's
    per-pixel variance at
    1 spp falls far below plain MIS's, and the two agree in the mean (each pixel's
    difference of 32-seed means against its standard error, over all sphere pixels)."""
    def radiance(d):
        d = np.asarray(d, np.float64)
        value = 0.3 + 0.5 * (d[..., 1] > 0) + 0.2 * d[..., 0]
        return np.repeat(value[..., None], 3, axis=-1)
    env = procedural.bake(LatLongMap, (64, 128, 3), radiance)
    # the least-squares fit recovers the model's step and its x term (the step is smeared
    # over one of 64 rows, 2.8°: the fit trades ~5 % of it for harmonics)
    control = ShControl(env)
    np.testing.assert_allclose(np.asarray(control.step).ravel(), 0.5, rtol=0.06)
    np.testing.assert_allclose(np.asarray(control.coefficients[3]).ravel(),
                               0.2 * math.sqrt(4 * math.pi / 3), rtol=0.01)
    scene = _sphere_under(env)
    # jitter=False: the same camera rays in every render, so the variance is the lighting's
    with_control = np.stack([np.asarray(render(scene, spp=1, seed=s, jitter=False))
                             for s in range(32)])
    monkeypatch.setattr(sampled, "sh_control", lambda env, cutoff: None)
    plain = np.stack([np.asarray(render(scene, spp=1, seed=100 + s, jitter=False))
                      for s in range(32)])
    sphere = plain.std(axis=0).sum(axis=-1) > 0
    assert sphere.sum() > 50
    ratio = plain.var(axis=0)[sphere].mean() / with_control.var(axis=0)[sphere].mean()
    assert ratio > 10, ratio       # measured ~10²: only the smeared step row is left
    error = np.sqrt((plain.var(axis=0) + with_control.var(axis=0)) / 32)[sphere]
    z = (plain.mean(axis=0) - with_control.mean(axis=0))[sphere] / np.maximum(error, 1e-12)
    # ~600 values of a t-like statistic: |z| < 5 everywhere is a false alarm rate < 1e-3
    assert np.abs(z).max() < 5, np.abs(z).max()


@pytest.mark.parametrize("scale", [1.0, 2.5])
def test_constant_environment_is_exact(scale):
    """A furnace: L − L̃ = 0, so every pixel of the sphere is ρ·s·L at 1 spp (float32), with
    the scene's environment scale s applied to the model as to every lookup (were it applied
    to one of the model's two terms only, the pixels would be off by (s − 1)·ρ·L)."""
    env = LatLongMap(np.full((16, 32, 3), 0.8, np.float32))
    scene = _sphere_under(env)
    scene.environment_scale = scale
    # edges=0: one sample per pixel, each on the sphere or beside it (more samples at the rim
    # would mix the two in its pixels)
    image = np.asarray(render(scene, spp=1, seed=3, edges=0))
    sphere = np.any(image != image[0, 0], axis=-1)
    assert sphere.sum() > 50
    expected = np.array([0.7, 0.6, 0.5]) * 0.8 * scale
    np.testing.assert_allclose(image[sphere], np.broadcast_to(expected, image[sphere].shape),
                               rtol=1e-5)


def test_refuses_a_non_environment():
    with pytest.raises(TypeError, match="ShControl\\(\\): env must be an EnvironmentMap"):
        ShControl(np.zeros((4, 8, 3)))
