"""Diffuse (irradiance) environment lighting: order-2 spherical harmonics, and the exact
cosine-convolved cube map to compare them with; differentiable in the environment's texels.

Ramamoorthi & Hanrahan 2001, "An Efficient Representation for Irradiance Environment Maps":
project the radiance L onto the 9 real spherical harmonics of order ≤ 2 (:mod:`diffenv.maps.sh`,
world coordinates) and evaluate E(n) = Σ Â_l L_lm Y_lm(n) with the cosine-lobe factors
Â₀ = π, Â₁ = 2π/3, Â₂ = π/4 (their eq. 8). The truncation error of order 2 is a few percent of
the irradiance for typical environments (their §3) and exactly 0 for environments that are
themselves of order ≤ 2 (constant, linear, quadratic in ω). :func:`irradiance_cube` is the
exact cosine convolution (the quadrature of :mod:`diffenv.maps.convolution`) for comparison.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

from .. import _checks
from . import _sampling, convert
from .base import EnvironmentMap
from .convolution import convolve_cube, cube_texel_centres, cube_texel_solid_angles, \
    downsample_cube
from .cube import CubeMap
from .frames import apply_rotation
from .sh import SH_COUNT, sh_evaluate, sh_project

#: Cosine-lobe convolution factors Â_l for l = 0, 1, 2 (R&H 2001, eq. 8).
SH_COSINE_FACTORS = (math.pi, 2 * math.pi / 3, math.pi / 4)

#: Largest face resolution of the default quadrature grid of a non-cube map.
MAX_GRID_RESOLUTION = 256


def quadrature_grid(env: EnvironmentMap, resolution: int | None = None
                    ) -> tuple[mi.Vector3f, mi.Float]:
    """World directions and solid angles of a cube grid on which to integrate ``env``: its own
    texels for a cube map, else faces of ``resolution`` (default max(16, H), capped at
    :data:`MAX_GRID_RESOLUTION`)."""
    if resolution is None:
        if isinstance(env, CubeMap):
            resolution = env.resolution
        else:
            # Oversample the source: a [H, ...] map has ~2H² texels, a cube grid 6N².
            resolution = int(min(max(16, env.shape[0]), MAX_GRID_RESOLUTION))
    n = _checks.count("irradiance_sh()", "resolution", resolution)
    return apply_rotation(env._to_world, cube_texel_centres(n)), cube_texel_solid_angles(n)


def irradiance_sh(env: EnvironmentMap, resolution: int | None = None) -> mi.Color3f:
    """The 9 order-2 spherical-harmonic coefficients L_lm of an environment's radiance.

    L_lm = ∫ L(ω) Y_lm(ω) dω by quadrature over the texel centres of a cube grid (exact
    solid angles): for a :class:`CubeMap` the default grid is its own, so the sum runs
    exactly over its texels; other maps are looked up (bilinearly) on a cube grid of
    ``resolution`` (default: max(16, H) faces, capped at :data:`MAX_GRID_RESOLUTION`).
    Differentiable in the texels.

    Args:
        env (EnvironmentMap): any map (its ``to_world`` is honoured: coefficients are in
            world coordinates).
        resolution (int | None): face resolution of the quadrature grid.

    Returns:
        mi.Color3f: width 9, lane k = coefficient k in the order of
        :func:`~diffenv.maps.sh.sh_basis` (radiance coefficients, *before* the cosine factors).
    """
    if not isinstance(env, EnvironmentMap):
        raise TypeError(f"irradiance_sh(): env must be an EnvironmentMap, got "
                        f"{type(env).__name__}")
    dirs, omega = quadrature_grid(env, resolution)
    return sh_project(dirs, env.lookup(dirs) * omega)


def eval_irradiance(sh: mi.Color3f, n: mi.Vector3f) -> mi.Color3f:
    """Irradiance E(n) = Σ Â_l L_lm Y_lm(n) from :func:`irradiance_sh` coefficients.

    Args:
        sh (mi.Color3f): width 9, from :func:`irradiance_sh`.
        n (mi.Vector3f): world normals (any length; zero/NaN give black).

    Returns:
        mi.Color3f: irradiance (W/m² per unit radiance); the outgoing radiance of a white
        Lambertian surface is E/π.
    """
    if dr.width(sh) != SH_COUNT:
        raise ValueError(f"eval_irradiance(): sh must have width {SH_COUNT} (order-2 "
                         f"coefficients from irradiance_sh), got width {dr.width(sh)}")
    unit, valid = _sampling.unit_direction(n)
    return dr.select(valid, sh_evaluate(sh, unit, SH_COSINE_FACTORS), 0)


def irradiance_cube(env: EnvironmentMap, resolution: int = 16,
                    source_resolution: int | None = None) -> CubeMap:
    """Exact cosine-convolved irradiance cube map E(n) = ∫ L(l)(n·l)⁺ dl (for comparison).

    The quadrature of :func:`~diffenv.maps.convolution.convolve_cube` with the cosine lobe,
    normalised so that Σ_j (n·l_j)⁺ Ω_j counts as π exactly (a constant L gives πL to rounding).

    Args:
        env (EnvironmentMap): the environment; a non-cube map is first resampled to a cube
            of ``source_resolution`` (default 32) faces.
        resolution (int): output face resolution (irradiance is smooth: 16 is plenty).
        source_resolution (int | None): cube resolution of the source (default: a CubeMap's
            own, downsampled to at most 32 since the cosine lobe is wide).
    """
    if isinstance(env, CubeMap):
        source = env
        target = source_resolution or min(env.resolution, 32)
        if target != env.resolution:
            # Resampled in the map's own frame (texel j looks up R·l_j), so the result keeps
            # the map's rotation R.
            source = downsample_cube(env, target) if env.resolution % target == 0 \
                else CubeMap._derived(convert.resample(env, CubeMap, (6, target, target, 3),
                                                       to_world=env._to_world),
                                      to_world=env._to_world)
    elif isinstance(env, EnvironmentMap):
        m = _checks.count("irradiance_cube()", "source_resolution", source_resolution or 32)
        source = env.to_cube(m)      # resampled in world directions: world frame
    else:
        raise TypeError(f"irradiance_cube(): env must be an EnvironmentMap, got "
                        f"{type(env).__name__}")
    data = convolve_cube(source, resolution, alpha=None, scale=math.pi)
    return CubeMap._derived(data, filter="linear", to_world=source._to_world)


__all__ = ["irradiance_sh", "eval_irradiance", "irradiance_cube", "quadrature_grid",
           "SH_COSINE_FACTORS", "MAX_GRID_RESOLUTION"]
