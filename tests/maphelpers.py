"""Checks shared by the environment-map tests (test_latlong, test_cylinder, test_sphere,
test_convert): numpy <-> Dr.Jit conversion, random directions, and the gradient and
invalid-direction checks every map must pass."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from diffenv.testing import scalar, texel_gradients

#: Channel weights of the scalar objective, distinct so a channel mix-up changes the gradient.
CHANNEL_WEIGHTS = (0.3, 0.5, 0.7)


def colors(c: mi.Color3f) -> np.ndarray:
    """``mi.Color3f`` of N lanes as a numpy ``(N, 3)`` array (one host sync)."""
    return np.array(c, dtype=np.float64).T.reshape(-1, 3)


def vectors(v: np.ndarray) -> mi.Vector3f:
    """A numpy ``(N, 3)`` array as a float32 ``mi.Vector3f``."""
    v = np.asarray(v, dtype=np.float32).reshape(-1, 3)
    return mi.Vector3f(v[:, 0], v[:, 1], v[:, 2])


def random_directions(rng: np.random.Generator, count: int) -> np.ndarray:
    """``count`` unit directions, uniform on the sphere, float32-exact ``(count, 3)`` float64."""
    v = rng.normal(size=(count, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return v.astype(np.float32).astype(np.float64)


def weighted(c: mi.Color3f) -> mi.Float:
    """Scalar per lane: the channel-weighted sum of a colour."""
    return CHANNEL_WEIGHTS[0] * c.x + CHANNEL_WEIGHTS[1] * c.y + CHANNEL_WEIGHTS[2] * c.z


def assert_texel_gradients(make_map, data: np.ndarray, directions: np.ndarray,
                           indices, what: str) -> None:
    """Reverse-mode texel gradients of ``sum(weighted(lookup))`` equal central FD.

    Lookups are linear in the texels, so central differences are exact up to float32 rounding
    of the objective: with h = 1e-2 and an objective of size ~N·1, the FD error is
    ~N·6e-8/h ≲ 1e-4 for the few hundred lanes used here; atol 2e-3 leaves margin.
    """
    d = vectors(directions)
    ad, fd = texel_gradients(lambda tensor: weighted(make_map(tensor).lookup(d)), data, indices)
    assert np.all(np.isfinite(ad)), f"{what}: non-finite AD gradient {ad}"
    assert np.allclose(ad, fd, rtol=1e-3, atol=2e-3), f"{what}: AD={ad}, FD={fd}"
    assert np.any(np.abs(fd) > 1e-3), f"{what}: the probed texels are never touched (FD={fd})"


def direction_gradient(env, d: np.ndarray, delta: np.ndarray) -> tuple[float, float]:
    """Forward-mode AD and central FD (h = 1e-3) of ``sum(weighted(env.lookup(d)))`` along
    the direction perturbation ``delta`` (both ``(N, 3)``), returned as ``(ad, fd)``."""
    dv = vectors(d)
    dr.enable_grad(dv)
    objective = dr.sum(weighted(env.lookup(dv)))
    dr.set_grad(dv, vectors(delta))
    dr.forward_to(objective)
    ad = scalar(dr.grad(objective))
    h = 1e-3
    fd = (scalar(weighted(env.lookup(vectors(d + h * delta))))
          - scalar(weighted(env.lookup(vectors(d - h * delta))))) / (2 * h)
    return ad, fd


def assert_invalid_directions_black(map_class, data: np.ndarray) -> None:
    """For both filters: zero, NaN and Inf directions give exactly 0, and no NaN reaches
    texel or direction gradients, while a valid lane in the same call is unaffected."""
    for filter in ("linear", "nearest"):
        _check_invalid_directions(map_class(data, filter=filter), f"{map_class.__name__} {filter}")


def _check_invalid_directions(env, what: str) -> None:
    inf, nan = float("inf"), float("nan")
    bad = np.array([[0, 0, 0], [nan, 0, 1], [0, inf, 0], [-inf, inf, 1], [nan, nan, nan],
                    [1e-45, 0, 0], [0.3, -0.5, 0.8]])
    tensor = mi.TensorXf(np.asarray(env.data))
    dr.enable_grad(tensor)
    env.data = tensor
    d = vectors(bad)
    dr.enable_grad(d)
    out = env.lookup(d)
    dr.backward(dr.sum(weighted(out)))
    values = colors(out)
    assert np.all(values[:5] == 0), f"{what}: invalid directions gave {values[:5]}"
    assert np.all(values[6] > 0), f"{what}: the valid lane gave {values[6]}"
    texel_grad = np.asarray(dr.grad(tensor))
    dir_grad = np.array(dr.grad(d))
    assert np.all(np.isfinite(texel_grad)), f"{what}: NaN/Inf in texel gradients"
    assert np.all(np.isfinite(dir_grad)), f"{what}: NaN/Inf in direction gradients {dir_grad}"
    assert np.all(dir_grad[:, :5] == 0), f"{what}: invalid lanes got gradients {dir_grad[:, :5]}"
