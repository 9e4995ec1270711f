"""Prefiltered environment maps: GGX-convolved cube-map chains (glossy) and order-2 spherical
harmonics irradiance (diffuse), all differentiable with respect to the base map's texels.

Conventions and sources
-----------------------
**Cube maps** follow :mod:`diffenv.maps.cube` (OpenGL faces +X, −X, +Y, −Y, +Z, −Z, texel
centres at (i + ½)/N, seamless bilinear lookup). The solid angle of a texel is computed
*exactly* (the area of the projected rectangle on the unit sphere, :func:`cube_texel_solid_angles`)
rather than with the centre approximation (2/N)²/(1 + sc² + tc²)^{3/2} of conventions.md §1.1,
so the texels of a face sum to 4π/6 and halving a face merges solid angles exactly.

**Glossy prefilter (split sum).** Karis 2013, "Real Shading in Unreal Engine 4" (SIGGRAPH course
notes), ``PrefilterEnvMap``: assume n = v = r, so the lobe around the reflection direction r is

    L_α(r) = ∫ L(l) D(h) (r·l)⁺ dl / ∫ D(h) (r·l)⁺ dl,    h = normalize(r + l),

with D the GGX (Trowbridge–Reitz) distribution of Mitsuba's ``MicrofacetDistribution::eval``
(mitsuba3@v3.9.1:include/mitsuba/render/microfacet.h), D(h) = α² / (π ((n·h)²(α² − 1) + 1)²).
With n = r, (n·h)² = (1 + r·l)/2, so no half vector is ever formed. (Karis importance-samples
h and weights L(l) by (n·l); the pdf of l is then D(h)/4, which gives exactly the weights
above.) diffenv evaluates the integral by **exact quadrature over the source texels**:
weight w_j = D(h_j)(r·l_j)⁺ Ω_j for every texel j of a source cube map, normalised by Σ_j w_j,
so a constant environment stays constant (to float32 rounding) and the weights sum to one.
Each output texel is a sum over *directions*, so every level is seamless (unlike per-face box
mips, which never mix texels across a face edge). The quadrature is deterministic (no noise);
its error comes from point-sampling the lobe at the source texel centres and is bounded by
choosing the source resolution per level: source texels are at most ``1/SOURCE_TEXELS_PER_ALPHA``
of α apart at a face centre (the base texels are used if they are not that fine). The measured
error is documented in :class:`PrefilteredCubeMap`.

Cost: O(output texels × source texels) per level, evaluated as one symbolic loop per level
(memory O(texels)); rough levels use low resolutions (:data:`MIN_LEVEL_RESOLUTION`), so the
sharpest level dominates. Gradients: the operator is linear in the texels, so it is a
``dr.CustomOp`` whose backward pass is the transposed sum (another loop), not a taped loop.

**Roughness interpolation.** :meth:`PrefilteredCubeMap.lookup` interpolates linearly in
√α (the "perceptual roughness" of Karis 2013 / UE4, where α = roughness²) between the two
neighbouring levels, and clamps beyond the last level. Level 0 is the map itself (α = 0).

**Diffuse irradiance.** Ramamoorthi & Hanrahan 2001, "An Efficient Representation for
Irradiance Environment Maps": project L onto the 9 real spherical harmonics of order ≤ 2
(ordering (l, m) = (0,0), (1,−1), (1,0), (1,1), (2,−2), (2,−1), (2,0), (2,1), (2,2); Y₁₋₁ ∝ y,
Y₁₀ ∝ z, Y₁₁ ∝ x, in world coordinates) and evaluate E(n) = Σ Â_l L_lm Y_lm(n) with the
cosine-lobe factors Â₀ = π, Â₁ = 2π/3, Â₂ = π/4. The truncation error of order 2 is below
3% of the irradiance for typical environments (R&H §3) and exactly 0 for environments that are
themselves of order ≤ 2 (constant, linear, quadratic in ω). :func:`irradiance_cube` is the
exact cosine convolution (same quadrature operator as the glossy prefilter) for comparison.
"""

from __future__ import annotations

import math
from typing import Sequence

import drjit as dr
import mitsuba as mi
import numpy as np

from . import _sampling
from .base import EnvironmentMap, _positive, apply_rotation
from .cube import CubeMap

#: Default GGX α of the levels after level 0 (α = 0, the map): roughness √α = ¼, ½, ¾, 1.
DEFAULT_ALPHAS = (0.0625, 0.25, 0.5625, 1.0)

#: Smallest face resolution of a prefiltered level (rough lobes are smooth, but the bilinear
#: lookup of a level needs a few texels per face to represent even a very blurry map).
MIN_LEVEL_RESOLUTION = 8

#: Default output resolution of a level: about this many output texels per α at a face centre
#: (texel spacing 2/N radians there). The filtered map varies on the scale of the lobe
#: (≈ 2α in l), so 4 texels per α keeps the bilinear-lookup error of the level small.
OUTPUT_TEXELS_PER_ALPHA = 4.0

#: Source texels per α for the quadrature (texel spacing 2/M ≤ α/2 at a face centre): the lobe
#: (half width ≈ 1.3α in l) is then covered by ≳ 3 samples per axis. See the error table in
#: :class:`PrefilteredCubeMap`.
SOURCE_TEXELS_PER_ALPHA = 4.0

#: Smallest source resolution of the quadrature: even a wide lobe needs the source's own
#: variation resolved (a box-averaged 2² or 4² face misplaces the mass of each texel by up to
#: a quarter of a face, a 1e-2 error for smooth maps at α = 1).
MIN_SOURCE_RESOLUTION = 16

_LOBES = ("ggx", "cosine")


# ------------------------------------------------------------------------------------------
#  Cube-map texel geometry
# ------------------------------------------------------------------------------------------

def _rect_solid_angle_corner(x, y):
    """Solid angle of the face rectangle [0, x] × [0, y] at distance 1 (signed)."""
    return dr.atan2(x * y, dr.sqrt(x * x + y * y + 1))


def cube_texel_solid_angles(resolution: int) -> mi.Float:
    """Exact solid angle of every texel of a cube map with ``resolution``² faces.

    Args:
        resolution (int): N, the face edge in texels.

    Returns:
        mi.Float: 6·N² values in storage order (face, row, column); they sum to 4π (each face
        to 4π/6) up to float32 rounding. The solid angle of the face rectangle
        [x0, x1] × [y0, y1] is A(x1, y1) − A(x0, y1) − A(x1, y0) + A(x0, y0) with
        A(x, y) = atan2(xy, √(x² + y² + 1)) (the projected-rectangle formula).
    """
    n = _positive("cube_texel_solid_angles()", "resolution", resolution)
    index = dr.arange(mi.UInt32, 6 * n * n)
    within = index % (n * n)
    row, col = within // n, within % n
    # Face coordinates in [−1, 1]; the solid angle is symmetric in the signs, so the face
    # orientation (which axis sc / tc runs along) does not matter here.
    x0, y0 = mi.Float(col) * (2.0 / n) - 1, mi.Float(row) * (2.0 / n) - 1
    x1, y1 = x0 + 2.0 / n, y0 + 2.0 / n
    return (_rect_solid_angle_corner(x1, y1) - _rect_solid_angle_corner(x0, y1)
            - _rect_solid_angle_corner(x1, y0) + _rect_solid_angle_corner(x0, y0))


def _texel_centres(resolution: int) -> mi.Vector3f:
    """Unit directions of the texel centres of a cube map with ``resolution``² faces."""
    return CubeMap._texel_directions((6, resolution, resolution, 1), 0.5, 0.5)


# ------------------------------------------------------------------------------------------
#  Lobes
# ------------------------------------------------------------------------------------------

def ggx_lobe(cos_rl: mi.Float, alpha: float) -> mi.Float:
    """Unnormalised split-sum weight D(h)·(r·l)⁺ of direction l around r (n = v = r).

    Args:
        cos_rl (mi.Float): r·l for unit r and l.
        alpha (float): GGX α > 0 (Mitsuba's ``alpha``).

    Returns:
        mi.Float: α²/(π((n·h)²(α² − 1) + 1)²)·max(r·l, 0), with (n·h)² = (1 + r·l)/2;
        written as α²(n·h)² + (1 − r·l)/2 in the denominator, which keeps its relative
        precision when α is small and l ≈ r.
    """
    a2 = float(alpha) ** 2
    denominator = a2 * 0.5 * (1 + cos_rl) + 0.5 * (1 - cos_rl)
    return dr.select(cos_rl > 0, (a2 / math.pi) * cos_rl / dr.square(denominator), 0)


def _lobe(kind: str, cos_rl: mi.Float, alpha: float) -> mi.Float:
    if kind == "ggx":
        return ggx_lobe(cos_rl, alpha)
    return dr.maximum(cos_rl, 0)     # cosine lobe: irradiance up to the factor π


def lobe_weights(direction, source_resolution: int, alpha: float | None) -> mi.Float:
    """The normalised quadrature weights of one output direction over a source cube grid.

    The weights used by :func:`convolve_cube` for the output texel whose direction is
    ``direction``: w_j = lobe(r·l_j)·Ω_j / Σ_k lobe(r·l_k)·Ω_k over all 6·N² texels j of a
    source cube map of resolution N. Meant for inspection and tests (they sum to one).

    Args:
        direction (array-like of 3 floats | mi.Vector3f of width 1): r (any length > 0).
        source_resolution (int): N of the source grid.
        alpha (float | None): GGX α > 0, or None for the cosine lobe.

    Returns:
        mi.Float: 6·N² weights in storage order.
    """
    owner = "lobe_weights()"
    n = _positive(owner, "source_resolution", source_resolution)
    kind = "cosine" if alpha is None else "ggx"
    if alpha is not None:
        alpha = _check_alpha(owner, "alpha", alpha)
    r, valid = _sampling.unit_direction(mi.Vector3f(direction))
    if not bool(dr.all(valid, axis=None)):
        raise ValueError(f"{owner}: direction must be finite and non-zero, got {direction!r}")
    weights = _lobe(kind, dr.dot(r, _texel_centres(n)), alpha) * cube_texel_solid_angles(n)
    return weights / dr.sum(weights)


# ------------------------------------------------------------------------------------------
#  The quadrature operator (linear in the texels; custom adjoint)
# ------------------------------------------------------------------------------------------

@dr.syntax
def _weighted_sum(targets: mi.Vector3f, sources: mi.Vector3f, source_weights: mi.Float,
                  values: mi.TensorXf, channels: int, kind: str, alpha: float):
    """Σ_j lobe(t_i·s_j)·ω_j·values_j and Σ_j lobe(t_i·s_j)·ω_j for every target lane i.

    One symbolic loop over the source lanes j (all target lanes in parallel), so the
    O(targets × sources) work never materialises more than O(targets) memory. Runs on
    detached values only (it is called from the custom op's primal and adjoint passes).
    """
    count = dr.width(sources)
    total = mi.Float(0)
    accumulated = mi.Color3f(0)
    j = mi.UInt32(0)
    while j < count:
        s = dr.gather(mi.Vector3f, sources, j)
        w = _lobe(kind, dr.dot(targets, s), alpha) * dr.gather(mi.Float, source_weights, j)
        accumulated += w * _sampling.fetch(values, j, channels, True)
        total += w
        j += 1
    return accumulated, total


def _flatten(color: mi.Color3f, channels: int) -> mi.Float:
    """Texel-major, channel-minor flat array (the tensor layout) of C = 1 or 3 channels."""
    return dr.ravel(color) if channels == 3 else mi.Float(color.x)


def _evaluated(value: mi.Float) -> mi.Float:
    """Evaluate an adjoint/tangent made by a symbolic loop before handing it back to Dr.Jit's
    AD traversal. Left lazy, the loop is traced into the traversal's own kernels, and when the
    source texels also feed other AD nodes recorded earlier (a plain lookup of the same map,
    or θ → exp(θ)) the accumulated gradient came out wrong (NaN, ±1e34 or doubled; measured
    with Dr.Jit 1.5.0, regression test ``test_prefilter.py::test13``)."""
    dr.eval(value)
    return value


class _Convolution(dr.CustomOp):
    """out_i = Σ_j w_ij·src_j / Σ_j w_ij, w_ij = lobe(r_i·l_j)·Ω_j (see :func:`convolve_cube`).

    The weights do not depend on the texels, so the operator is linear: the forward
    derivative is the same sum applied to the tangent, and the adjoint is the transposed sum
    src̄_j = Ω_j Σ_i lobe(r_i·l_j)·out̄_i / Z_i, another symbolic loop (over output texels).
    """

    def eval(self, source: mi.Float, source_resolution: int, resolution: int, channels: int,
             kind: str, alpha: float, scale: float):
        self.setup = (source_resolution, resolution, channels, kind, alpha, scale)
        self.targets = _texel_centres(resolution)
        self.sources = _texel_centres(source_resolution)
        self.source_omega = cube_texel_solid_angles(source_resolution)
        values = mi.TensorXf(source, shape=(6 * source_resolution ** 2, channels))
        accumulated, total = _weighted_sum(self.targets, self.sources, self.source_omega,
                                           values, channels, kind, alpha)
        # A direction whose lobe misses every source texel cannot occur (the lobe is positive
        # on a hemisphere), but guard the division anyway so no NaN can ever appear.
        self.inv_total = scale * dr.rcp(dr.select(total > 0, total, 1))
        dr.eval(self.inv_total)
        return _flatten(accumulated * self.inv_total, channels)

    def _apply(self, tangent: mi.Float) -> mi.Float:
        source_resolution, _, channels, kind, alpha, _ = self.setup
        values = mi.TensorXf(tangent, shape=(6 * source_resolution ** 2, channels))
        accumulated, _ = _weighted_sum(self.targets, self.sources, self.source_omega, values,
                                       channels, kind, alpha)
        return _flatten(accumulated * self.inv_total, channels)

    def forward(self):
        self.set_grad_out(_evaluated(self._apply(self.grad_in("source"))))

    def backward(self):
        _, resolution, channels, kind, alpha, _ = self.setup
        weighted = mi.TensorXf(self.grad_out(), shape=(6 * resolution ** 2, channels))
        # Fold 1/Z_i into the output adjoint, then sum over output texels i per source lane j.
        per_target = _sampling.fetch(weighted, dr.arange(mi.UInt32, 6 * resolution ** 2),
                                     channels, True) * self.inv_total
        scaled = mi.TensorXf(_flatten(per_target, channels), shape=(6 * resolution ** 2, channels))
        ones = dr.full(mi.Float, 1.0, 6 * resolution ** 2)
        accumulated, _ = _weighted_sum(self.sources, self.targets, ones, scaled, channels,
                                       kind, alpha)
        self.set_grad_in("source", _evaluated(_flatten(accumulated * self.source_omega, channels)))

    def name(self):
        return "diffenv.convolve_cube"


def convolve_cube(source: CubeMap, resolution: int, alpha: float | None = None,
                  scale: float = 1.0) -> mi.TensorXf:
    """Normalised lobe convolution of a cube map, by exact quadrature over its texels.

    out(r_i) = scale · Σ_j w_ij L_j / Σ_j w_ij with w_ij = lobe(r_i·l_j)·Ω_j, where r_i are the
    texel centres of the output cube grid, l_j and Ω_j the source texel centres and exact
    solid angles, and lobe = :func:`ggx_lobe` (``alpha`` given) or the cosine lobe
    (``alpha=None``; with ``scale=π`` this is the irradiance E(r) = ∫ L (r·l)⁺ dl).
    The source's ``to_world`` is carried over by the caller (the output is in the source frame).

    Args:
        source (CubeMap): the map to filter (its texels are point samples of L; its
            ``filter`` is irrelevant here). Gradients flow to ``source.data``.
        resolution (int): face resolution of the output.
        alpha (float | None): GGX α > 0, or None for the cosine lobe.
        scale (float): factor applied to the normalised sum.

    Returns:
        mi.TensorXf: ``[6, resolution, resolution, C]``.
    """
    owner = "convolve_cube()"
    if not isinstance(source, CubeMap):
        raise TypeError(f"{owner}: source must be a CubeMap, got {type(source).__name__}")
    n = _positive(owner, "resolution", resolution)
    kind = "cosine" if alpha is None else "ggx"
    if alpha is not None:
        alpha = _check_alpha(owner, "alpha", alpha)
    flat = dr.custom(_Convolution, source.data.array, source.resolution, n, source.channels,
                     kind, alpha, float(scale))
    return mi.TensorXf(flat, shape=(6, n, n, source.channels))


# ------------------------------------------------------------------------------------------
#  Solid-angle-weighted downsampling (exact: halving merges four texels' solid angles)
# ------------------------------------------------------------------------------------------

def downsample_cube(cube: CubeMap, resolution: int) -> CubeMap:
    """Average ``cube`` onto a coarser cube grid, each texel weighted by its solid angle.

    The result's texel is ∫ L dω / Ω over its footprint (for the piecewise-constant source),
    so integrals over the sphere are preserved exactly. Differentiable (gathers).

    Args:
        cube (CubeMap): source, face resolution N.
        resolution (int): target M; N must be M times a power of two.
    """
    owner = "downsample_cube()"
    m = _positive(owner, "resolution", resolution)
    n, channels = cube.resolution, cube.channels
    factor = n // m
    if n % m or factor & (factor - 1):
        raise ValueError(f"{owner}: the source resolution {n} must be resolution={m} times a "
                         f"power of two")
    data = cube.data
    while n > m:
        half = n // 2
        index = dr.arange(mi.UInt32, 6 * half * half)
        face = index // (half * half)
        within = index % (half * half)
        row, col = within // half, within % half
        omega = cube_texel_solid_angles(n)
        total, omega_total = mi.Color3f(0), mi.Float(0)
        for dy in (0, 1):
            for dx in (0, 1):
                child = face * (n * n) + (2 * row + dy) * n + 2 * col + dx
                w = dr.gather(mi.Float, omega, child)
                total += w * _sampling.fetch(data, child, channels, True)
                omega_total += w
        data = mi.TensorXf(_flatten(total / omega_total, channels),
                           shape=(6, half, half, channels))
        n = half
    return CubeMap._derived(data, filter=cube.filter, to_world=cube._to_world)


# ------------------------------------------------------------------------------------------
#  The prefiltered chain
# ------------------------------------------------------------------------------------------

def _default_resolution(alpha: float, base_resolution: int) -> int:
    wanted = OUTPUT_TEXELS_PER_ALPHA / alpha
    n = MIN_LEVEL_RESOLUTION
    while n < wanted and n < base_resolution:
        n *= 2
    return min(n, max(base_resolution, MIN_LEVEL_RESOLUTION))


def _source_resolution(alpha: float, base_resolution: int) -> int:
    """Coarsest power-of-two reduction of the base with ≥ SOURCE_TEXELS_PER_ALPHA / α texels
    per face (texel spacing 2/M ≤ 2α/SOURCE_TEXELS_PER_ALPHA) and ≥ MIN_SOURCE_RESOLUTION,
    or the base itself."""
    m = base_resolution
    while m % 2 == 0 and m // 2 >= max(SOURCE_TEXELS_PER_ALPHA / alpha, MIN_SOURCE_RESOLUTION):
        m //= 2
    return m


def prefilter_ggx(cube: CubeMap, alphas: Sequence[float] = DEFAULT_ALPHAS,
                  resolutions: Sequence[int] | None = None) -> list[CubeMap]:
    """GGX split-sum prefiltered versions of ``cube``, one per α (see the module docstring).

    Args:
        cube (CubeMap): the environment (differentiable: gradients reach ``cube.data``).
        alphas (sequence of float): GGX α of each level, each in (0, 4] (Mitsuba's ``alpha``).
        resolutions (sequence of int | None): face resolution of each level; default: about
            :data:`OUTPUT_TEXELS_PER_ALPHA`/α, a power of two between
            :data:`MIN_LEVEL_RESOLUTION` and the base resolution.

    Returns:
        list[CubeMap]: one seamless bilinear cube map per α (same ``to_world`` as ``cube``).
    """
    owner = "prefilter_ggx()"
    if not isinstance(cube, CubeMap):
        raise TypeError(f"{owner}: cube must be a CubeMap (convert other maps with "
                        f"map.to_cube(N)), got {type(cube).__name__}")
    alphas = [_check_alpha(owner, f"alphas[{k}]", a) for k, a in enumerate(alphas)]
    if resolutions is None:
        resolutions = [_default_resolution(a, cube.resolution) for a in alphas]
    elif len(resolutions) != len(alphas):
        raise ValueError(f"{owner}: resolutions must have one entry per alpha ({len(alphas)}), "
                         f"got {len(resolutions)}")
    levels = []
    sources = {cube.resolution: cube}     # downsampled sources are shared between levels
    for alpha, resolution in zip(alphas, resolutions):
        m = _source_resolution(alpha, cube.resolution)
        if m not in sources:
            sources[m] = downsample_cube(cube, m)
        data = convolve_cube(sources[m], _positive(owner, "resolutions[k]", resolution),
                             alpha)
        levels.append(CubeMap._derived(data, filter="linear", to_world=cube._to_world))
    return levels


class PrefilteredCubeMap:
    """A cube map and its GGX-prefiltered versions, with a lookup trilinear in (d, √α).

    .. code-block:: python

        env = CubeMap(faces)                             # grad-enabled data is fine
        pre = PrefilteredCubeMap(env)                    # levels α = 0, 1/16, 1/4, 9/16, 1
        radiance = pre.lookup(reflected_dirs, alpha)     # alpha: float or mi.Float per lane
        dr.backward(dr.sum(radiance)); dr.grad(env.data) # gradients reach the base texels

    Level 0 is ``base`` itself (α = 0). Level k ≥ 1 is :func:`prefilter_ggx` at ``alphas[k-1]``.
    Rebuild the object after changing ``base.data`` (e.g. every optimisation step).

    Accuracy of the levels (exact quadrature, deterministic): against the analytic convolution
    of Legendre environments P_l(ω·a) (Funk–Hecke: the filtered map is λ_l(α)·P_l(r·a)), the
    level texels agree within 2.5e-3 of the amplitude for l ≤ 8, α ∈ [1/16, 1] and a 128²
    base with this module's defaults (and ≤ 3e-3 for the 32² base of tests/test_prefilter.py).
    The error grows once α < ~2/N (the lobe narrower than a base texel: the level then tends
    to a nearest-texel resampling of the base). Looking a level up adds the seamless bilinear
    interpolation of its texels, and α between levels adds the linear-in-√α blend, which
    dominates for α far from every α_k (the usual split-sum mip approximation; add levels).

    Cost: O(texels_out × texels_in) per level; the defaults on a 128² base take ~5 s on two
    CPU cores (the α = 1/16 level, 64² × 64², dominates), far less on a GPU.

    Args:
        base (CubeMap): the environment.
        alphas (sequence of float): increasing positive GGX α of levels 1.. (default
            :data:`DEFAULT_ALPHAS`).
        resolutions (sequence of int | None): face resolution per level 1.. (default: see
            :func:`prefilter_ggx`).

    Raises:
        TypeError: ``base`` not a CubeMap. ValueError: α not increasing or out of (0, 4].
    """

    def __init__(self, base: CubeMap, alphas: Sequence[float] = DEFAULT_ALPHAS,
                 resolutions: Sequence[int] | None = None):
        owner = "PrefilteredCubeMap()"
        if not isinstance(base, CubeMap):
            raise TypeError(f"{owner}: base must be a CubeMap (convert other maps with "
                            f"map.to_cube(N)), got {type(base).__name__}")
        alphas = tuple(_check_alpha(owner, f"alphas[{k}]", a) for k, a in enumerate(alphas))
        if any(b <= a for a, b in zip(alphas, alphas[1:])):
            raise ValueError(f"{owner}: alphas must be strictly increasing, got {list(alphas)}")
        self.base = base
        self.alphas = (0.0,) + alphas
        self.levels = [base] + prefilter_ggx(base, alphas, resolutions)

    def __len__(self) -> int:
        return len(self.levels)

    def lookup(self, d: mi.Vector3f, alpha, active: mi.Bool | bool = True) -> mi.Color3f:
        """Prefiltered radiance around direction ``d`` for GGX roughness ``alpha``.

        Linear in √α between the two neighbouring levels (clamped to [0, α_max]); each level is
        a seamless bilinear cube lookup, so the whole lookup is trilinear.

        Args:
            d (mi.Vector3f): world directions (any length; zero/NaN give black).
            alpha (float | mi.Float): GGX α per lane (or one for all).
            active (mi.Bool | bool): lanes to evaluate.
        """
        roots = [math.sqrt(a) for a in self.alphas]
        alpha = mi.Float(alpha)
        # fmin/fmax, not dr.clip (which propagates NaN): a NaN α reads level 0, not NaN.
        alpha = dr.select(dr.isnan(alpha), 0, alpha)
        u = dr.sqrt(dr.fmin(dr.fmax(alpha, 0), self.alphas[-1]))
        result = mi.Color3f(0)
        for k, level in enumerate(self.levels):
            weight = mi.Float(0)
            if k > 0:      # rising edge of the hat on [u_{k-1}, u_k]
                rising = (u - roots[k - 1]) / (roots[k] - roots[k - 1])
                weight = dr.select((u > roots[k - 1]) & (u <= roots[k]), rising, weight)
            if k + 1 < len(roots):     # falling edge on [u_k, u_{k+1}]
                falling = (roots[k + 1] - u) / (roots[k + 1] - roots[k])
                weight = dr.select((u > roots[k]) & (u < roots[k + 1]), falling, weight)
            if k == 0:
                weight = dr.select(u <= roots[0], 1, weight)
            if k == len(roots) - 1:
                weight = dr.select(u >= roots[k], 1, weight)
            lane = mi.Bool(active) & (weight > 0)
            result += weight * level.lookup(d, lane)
        return result

    def __repr__(self) -> str:
        levels = ", ".join(f"α={a:g}: {lv.resolution}²" for a, lv in zip(self.alphas, self.levels))
        return f"PrefilteredCubeMap({levels})"


# ------------------------------------------------------------------------------------------
#  Diffuse: order-2 spherical harmonics (Ramamoorthi & Hanrahan 2001) and the exact cosine map
# ------------------------------------------------------------------------------------------

#: Cosine-lobe convolution factors Â_l for l = 0, 1, 2 (R&H 2001, eq. 8).
SH_COSINE_FACTORS = (math.pi, 2 * math.pi / 3, math.pi / 4)

#: Band l of each of the 9 coefficients.
SH_BANDS = (0, 1, 1, 1, 2, 2, 2, 2, 2)


def sh_basis(d: mi.Vector3f) -> list[mi.Float]:
    """The 9 real SH basis functions of order ≤ 2 at unit directions ``d`` (R&H 2001, eq. 3).

    Order (l, m): (0,0), (1,−1), (1,0), (1,1), (2,−2), (2,−1), (2,0), (2,1), (2,2).
    """
    x, y, z = d.x, d.y, d.z
    c0 = 0.5 * math.sqrt(1 / math.pi)              # 0.282095
    c1 = math.sqrt(3 / (4 * math.pi))              # 0.488603
    c2 = 0.5 * math.sqrt(15 / math.pi)             # 1.092548
    c20 = 0.25 * math.sqrt(5 / math.pi)            # 0.315392
    c22 = 0.25 * math.sqrt(15 / math.pi)           # 0.546274
    return [mi.Float(c0) + 0 * x, c1 * y, c1 * z, c1 * x,
            c2 * x * y, c2 * y * z, c20 * (3 * z * z - 1), c2 * x * z, c22 * (x * x - y * y)]


def _quadrature_grid(env: EnvironmentMap, resolution: int | None
                     ) -> tuple[mi.Vector3f, mi.Float, int]:
    """World directions and solid angles of a cube grid on which to integrate ``env``."""
    owner = "irradiance_sh()"
    if resolution is None:
        if isinstance(env, CubeMap):
            resolution = env.resolution
        else:
            # Oversample the source: a [H, ...] map has ~2H² texels, a cube grid 6N².
            resolution = int(min(max(16, env.shape[0]), 256))
    n = _positive(owner, "resolution", resolution)
    local = _texel_centres(n)
    return apply_rotation(env._to_world, local), cube_texel_solid_angles(n), n


def irradiance_sh(env: EnvironmentMap, resolution: int | None = None) -> mi.Color3f:
    """The 9 order-2 spherical-harmonic coefficients L_lm of an environment's radiance.

    L_lm = ∫ L(ω) Y_lm(ω) dω by quadrature over the texel centres of a cube grid (exact
    solid angles): for a :class:`CubeMap` the default grid is its own, so the sum runs
    exactly over its texels; other maps are looked up (bilinearly) on a cube grid of
    ``resolution`` (default: max(16, H) faces, capped at 256). Differentiable in the texels.

    Args:
        env (EnvironmentMap): any map (its ``to_world`` is honoured: coefficients are in
            world coordinates).
        resolution (int | None): face resolution of the quadrature grid.

    Returns:
        mi.Color3f: width 9, lane k = coefficient k in the order of :func:`sh_basis`
        (radiance coefficients, *before* the cosine factors Â_l).
    """
    if not isinstance(env, EnvironmentMap):
        raise TypeError(f"irradiance_sh(): env must be an EnvironmentMap, got "
                        f"{type(env).__name__}")
    dirs, omega, _ = _quadrature_grid(env, resolution)
    radiance = env.lookup(dirs) * omega
    count = dr.width(omega)
    # One kernel for all 9 coefficients: lane k·count + j holds L_j Ω_j Y_k(ω_j); block sums.
    lane = dr.arange(mi.UInt32, 9 * count)
    k, j = lane // count, lane % count
    d = dr.gather(mi.Vector3f, dirs, j)
    basis = sh_basis(d)
    y = basis[8]
    for index in range(7, -1, -1):
        y = dr.select(k == index, basis[index], y)
    products = dr.gather(mi.Color3f, radiance, j) * y
    return dr.block_sum(products, count)


def eval_irradiance(sh: mi.Color3f, n: mi.Vector3f) -> mi.Color3f:
    """Irradiance E(n) = Σ Â_l L_lm Y_lm(n) from :func:`irradiance_sh` coefficients.

    Args:
        sh (mi.Color3f): width 9, from :func:`irradiance_sh`.
        n (mi.Vector3f): world normals (any length; zero/NaN give black).

    Returns:
        mi.Color3f: irradiance (W/m² per unit radiance); the outgoing radiance of a white
        Lambertian surface is E/π.
    """
    if dr.width(sh) != 9:
        raise ValueError(f"eval_irradiance(): sh must have width 9 (order-2 coefficients from "
                         f"irradiance_sh), got width {dr.width(sh)}")
    unit, valid = _sampling.unit_direction(n)
    basis = sh_basis(unit)
    result = mi.Color3f(0)
    for k in range(9):
        coefficient = dr.gather(mi.Color3f, sh, mi.UInt32(k))
        result += (SH_COSINE_FACTORS[SH_BANDS[k]] * basis[k]) * coefficient
    return dr.select(valid, result, 0)


def irradiance_cube(env: EnvironmentMap, resolution: int = 16,
                    source_resolution: int | None = None) -> CubeMap:
    """Exact cosine-convolved irradiance cube map E(n) = ∫ L(l)(n·l)⁺ dl (for comparison).

    The quadrature of :func:`convolve_cube` with the cosine lobe, normalised so that
    Σ_j (n·l_j)⁺ Ω_j counts as π exactly (a constant L gives πL to rounding).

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
            source = downsample_cube(env, target) if env.resolution % target == 0 \
                else CubeMap._derived(env._resample(CubeMap, (6, target, target, env.channels)),
                                      to_world=env._to_world)
    elif isinstance(env, EnvironmentMap):
        m = _positive("irradiance_cube()", "source_resolution", source_resolution or 32)
        source = env.to_cube(m)      # resampled in world directions: world frame
    else:
        raise TypeError(f"irradiance_cube(): env must be an EnvironmentMap, got "
                        f"{type(env).__name__}")
    data = convolve_cube(source, resolution, alpha=None, scale=math.pi)
    return CubeMap._derived(data, filter="linear", to_world=source._to_world)


# ------------------------------------------------------------------------------------------
#  Validation helpers
# ------------------------------------------------------------------------------------------

def _check_alpha(owner: str, name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise TypeError(f"{owner}: {name} must be a float GGX alpha, got "
                        f"{type(value).__name__}")
    alpha = float(value)
    if not (0 < alpha <= 4):
        raise ValueError(f"{owner}: {name} must be a GGX alpha in (0, 4], got {value!r}")
    return alpha


__all__ = ["PrefilteredCubeMap", "prefilter_ggx", "convolve_cube", "downsample_cube",
           "cube_texel_solid_angles", "ggx_lobe", "lobe_weights", "irradiance_sh",
           "eval_irradiance", "irradiance_cube", "sh_basis", "DEFAULT_ALPHAS",
           "SH_COSINE_FACTORS"]
