"""Behaviour shared by every environment map through the base class (diffenv/maps/base.py)."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from diffenv.maps import CubeMap, CylinderMap, LatLongMap, SphereMap

MAPS = {
    "cube": lambda rng: CubeMap(rng.random((6, 8, 8, 3), dtype=np.float32)),
    "latlong": lambda rng: LatLongMap(rng.random((8, 16, 3), dtype=np.float32)),
    "cylinder": lambda rng: CylinderMap(rng.random((8, 16, 3), dtype=np.float32)),
    "sphere": lambda rng: SphereMap(rng.random((16, 16, 3), dtype=np.float32)),
}


@pytest.mark.parametrize("kind", sorted(MAPS))
def test01_assume_unit_is_the_same_lookup(kind, np_rng):
    """lookup(d, assume_unit=True) (the renderer's fast path) equals the length-robust lookup
    for unit directions, and still returns black for zero, NaN and infinite ones."""
    env = MAPS[kind](np_rng)
    d = np_rng.normal(size=(3, 500)).astype(np.float32)
    d /= np.linalg.norm(d, axis=0)
    d = np.concatenate([d, np.array([[0, np.nan, np.inf], [0, 0, 0], [0, 1, 0]], np.float32)],
                       axis=1)
    fast = np.array(env.lookup(mi.Vector3f(d), assume_unit=True))
    robust = np.array(env.lookup(mi.Vector3f(d)))
    # the robust path divides by the largest component before normalising: the unit vectors
    # it then uses differ by a few ulp, which bilinear weights pass on at ~1e-6 of a texel
    np.testing.assert_allclose(fast, robust, atol=2e-5)
    assert np.all(fast[:, -3:] == 0), fast[:, -3:]


@pytest.mark.parametrize("kind", sorted(MAPS))
def test02_rotated_lookup_is_one_lazy_kernel(kind, np_rng):
    """A lookup through a to_world rotation records lazily (no kernel runs before dr.eval, i.e.
    no host round trip through numpy) and then evaluates as a single kernel."""
    data = MAPS[kind](np_rng).data
    rotation = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], np.float32)   # 90° about z
    env = type(MAPS[kind](np_rng))(data, to_world=rotation) if kind != "sphere" else \
        SphereMap(data, to_eye=rotation.T)
    d = mi.Vector3f(np_rng.normal(size=(3, 64)).astype(np.float32))
    dr.eval(d)
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        dr.kernel_history_clear()
        color = env.lookup(d)
        launched_before_eval = len(dr.kernel_history([dr.KernelType.JIT]))
        dr.eval(color)
        launched = len(dr.kernel_history([dr.KernelType.JIT]))
    assert launched_before_eval == 0 and launched == 1, (launched_before_eval, launched)


@pytest.mark.parametrize("kind", sorted(MAPS))
def test03_conversions_stay_lazy(kind, np_rng):
    """Converting a map records the resampling without running anything (no finiteness check
    and host sync on library-derived data), so a fit can convert every iteration for free;
    user data is still checked (NaN texels are refused)."""
    env = MAPS[kind](np_rng)
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        dr.kernel_history_clear()
        converted = [env.to_cube(4), env.to_latlong(4), env.to_cylinder(4), env.to_sphere(4)]
        launched = len(dr.kernel_history([dr.KernelType.JIT]))
    assert launched == 0, f"{launched} kernels ran while converting"
    assert all(np.all(np.isfinite(np.array(c.data))) for c in converted)
    bad = np.array(env.data)
    bad.flat[0] = np.nan
    with pytest.raises(ValueError, match="must be finite"):
        type(env)(mi.TensorXf(bad)) if kind != "sphere" else SphereMap(mi.TensorXf(bad))
