"""diffenv.sampling: Sobol points, environment, bright-set and GGX sampling, the fast lookup,
the unbiased estimators (the renderer's use of them: tests/test_unbiased.py).

Statistical tests use fixed seeds, so each passes or fails deterministically; the stated
false-alarm rate is the probability that a correct implementation would fail for a seed drawn
at random. Every χ² test runs at 1e-3, each Mitsuba comparison at 1e-3 per family (Šidák over
pixels × channels) plus 1e-3 for the image mean, each furnace and quadrature check at ≥ 5σ.
"""

import math
import time

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from diffenv import procedural
from diffenv.maps import CubeMap, LatLongMap, SphereMap
from diffenv.maps.cube import cube_direction, cube_face_uv
from diffenv.sampling import (BrightSampler, EnvironmentSampler, Radiance, bright_sampler,
                              diffuse_unbiased, environment_radiance, environment_sampler, ggx,
                              mis_weight, qmc, sky_sampler, specular_unbiased)
from diffenv.sampling.cache import SKY_RESOLUTION
from diffenv.sampling.environment import SUN_THRESHOLD
from diffenv.sampling.sky import SkySampler

ALPHA = 1e-3          # false-alarm rate of each statistical test (module docstring)
SUN = (0.4, 0.6, 0.7)


# ------------------------------------------------------------------------------------------
#  Statistics (Numerical Recipes' continued fractions; no SciPy in the environment)
# ------------------------------------------------------------------------------------------

def _continued_fraction(terms, limit=1000, eps=1e-15):
    """1/(1 + a₁/(1 + a₂/(1 + …))) for a_m = ``terms(m)``, by the modified Lentz method."""
    tiny = 1e-300
    c, d, f = 1.0, 0.0, 1.0
    for m in range(1, limit):
        a = terms(m)
        d = 1.0 + a * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + a / c
        c = c if abs(c) > tiny else tiny
        f *= c * d
        if abs(c * d - 1.0) < eps:
            break
    return 1.0 / f


def _beta_regularized(a, b, x):
    """I_x(a, b) (Numerical Recipes, §6.4, ``betai``/``betacf``)."""
    if x <= 0 or x >= 1:
        return float(x >= 1)
    if x > (a + 1) / (a + b + 2):
        return 1.0 - _beta_regularized(b, a, 1 - x)
    log_front = (math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b)
                 + a * math.log(x) + b * math.log1p(-x))

    def terms(j):
        m = j // 2
        if j % 2:
            return -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1))
        return m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m))
    return math.exp(log_front) / a * _continued_fraction(terms)


def t_two_sided_p(t, dof):
    """P(|T| ≥ |t|) for Student's t with ``dof`` degrees of freedom."""
    return _beta_regularized(0.5 * dof, 0.5, dof / (dof + t * t))


def chi2_sf(x, dof):
    """P(X ≥ x) for χ² with ``dof`` degrees of freedom (regularized upper gamma, NR 6.2)."""
    a, y = 0.5 * dof, 0.5 * x
    log_front = -y + a * math.log(y) - math.lgamma(a)
    if y < a + 1:       # series for the lower gamma
        term = total = 1.0 / a
        for n in range(1, 10000):
            term *= y / (a + n)
            total += term
            if term < total * 1e-15:
                break
        return 1.0 - total * math.exp(log_front)
    b = y + 1 - a
    return math.exp(log_front) / b * _continued_fraction(
        lambda m: -m * (m - a) / ((b + 2 * m - 2) * (b + 2 * m)))


def chi2_test(observed, expected, min_expected=5.0):
    """p-value of Pearson's χ² with bins of expected count < ``min_expected`` pooled."""
    observed, expected = np.asarray(observed, float), np.asarray(expected, float)
    small = expected < min_expected
    obs = np.append(observed[~small], observed[small].sum())
    exp = np.append(expected[~small], expected[small].sum())
    keep = exp > 0
    assert np.all(obs[~keep] == 0), "samples fell where the pdf is zero"
    statistic = float(np.sum((obs[keep] - exp[keep]) ** 2 / exp[keep]))
    return chi2_sf(statistic, int(keep.sum()) - 1)


def test_statistics_helpers_match_known_values():
    # table values: t(10) two-sided 5 % point 2.228139, t(30) 0.1 % point 3.645959;
    # χ²(10) upper 5 % point 18.307038, χ²(100) upper 0.1 % point 149.449
    assert t_two_sided_p(2.228139, 10) == pytest.approx(0.05, rel=1e-5)
    assert t_two_sided_p(3.645959, 30) == pytest.approx(1e-3, rel=1e-4)
    assert t_two_sided_p(0.0, 7) == pytest.approx(1.0)
    assert chi2_sf(18.307038, 10) == pytest.approx(0.05, rel=1e-5)
    assert chi2_sf(149.449, 100) == pytest.approx(1e-3, rel=1e-3)
    assert chi2_sf(1.0, 400) == pytest.approx(1.0)


# ------------------------------------------------------------------------------------------
#  Sobol points
# ------------------------------------------------------------------------------------------

def _pair(pixels, count, pair=0, dimensions=(0, 1), seed=3):
    lane = dr.arange(mi.UInt32, pixels * count)
    seeds = qmc.pixel_seed(lane // count, seed)
    x, y = qmc.sample_pair(seeds, lane % count, pair, dimensions)
    return np.array(x).reshape(pixels, count), np.array(y).reshape(pixels, count)


def test_sobol_first_points_are_joe_kuo():
    index = dr.arange(mi.UInt32, 8)
    points = [np.array(qmc.to_unit_float(qmc.sobol(index, d))) for d in range(3)]
    assert points[0].tolist() == [0, .5, .25, .75, .125, .625, .375, .875]
    assert points[1].tolist() == [0, .5, .75, .25, .625, .125, .375, .875]
    assert points[2].tolist() == [0, .5, .75, .25, .375, .875, .625, .125]
    assert qmc.direction_numbers(1)[:4] == (0x80000000, 0xC0000000, 0xA0000000, 0xF0000000)


@pytest.mark.parametrize("m", [4, 7, 10])
def test_each_pixel_pair_is_a_0_m_2_net(m):
    """Every elementary interval of area 2^-m (2^-a × 2^-(m-a), a = 0..m) holds one point."""
    count = 1 << m
    for pair in (0, 1, 2):
        x, y = _pair(16, count, pair)
        assert np.all((x >= 0) & (x < 1) & (y >= 0) & (y < 1))
        for a in range(m + 1):
            cell = np.floor(x * (1 << a)).astype(np.int64) * (1 << (m - a)) \
                + np.floor(y * (1 << (m - a))).astype(np.int64)
            assert np.all(np.sort(cell, axis=1) == np.arange(count)), (pair, a)


@pytest.mark.parametrize("m", [0, 3, 6])
def test_pairs_of_few_bits_are_the_same_nets(m):
    """``bits=m`` (indices below 2**m) shuffles only those bits: still a (0, m, 2)-net per
    pixel and pair, scrambled differently per pixel; ``index_bits`` is ⌈log2 count⌉."""
    count = 1 << m
    lane = dr.arange(mi.UInt32, 16 * count)
    seeds = qmc.pixel_seed(lane // count, 3)
    x, y = (np.array(c).reshape(16, count)
            for c in qmc.sample_pair(seeds, lane % count, 2, bits=m))
    for a in range(m + 1):
        cell = np.floor(x * (1 << a)).astype(np.int64) * (1 << (m - a)) \
            + np.floor(y * (1 << (m - a))).astype(np.int64)
        assert np.all(np.sort(cell, axis=1) == np.arange(count)), a
    assert len(np.unique(x[:, 0])) == 16
    assert [qmc.index_bits(c) for c in (1, 2, 3, 4, 5, 64, 65)] == [0, 1, 2, 2, 3, 6, 7]
    sequence = qmc.PixelSequence(lane // count, lane % count, count, 3)
    assert np.array_equal(np.array(sequence.pair(2)[0]).reshape(16, count), x)


def test_other_sobol_dimensions_are_stratified_and_pixels_differ():
    x, y = _pair(8, 64, pair=1, dimensions=(3, 5))
    for values in (x, y):
        assert np.all(np.sort(np.floor(values * 64), axis=1) == np.arange(64))
    assert not np.allclose(x[0], x[1])               # every pixel has its own scrambling
    x2, _ = _pair(8, 64, pair=2, dimensions=(3, 5))
    assert not np.allclose(x, x2)                    # and so has every pair
    # pairs of one pixel are independent: the correlation of (pair 1).x and (pair 2).x
    a, _ = _pair(256, 256, pair=1)
    b, _ = _pair(256, 256, pair=2)
    assert abs(np.corrcoef(a.ravel(), b.ravel())[0, 1]) < 5 / math.sqrt(a.size)


def test_qmc_mean_converges_faster_than_random(np_rng):
    """RMS error of a smooth integral over 256 pixels: Owen-scrambled nets reach O(N^-1.5),
    random points O(N^-0.5)."""
    def f(x, y):
        return np.exp(x) * np.cos(0.5 * np.pi * y)
    exact = (math.e - 1) * 2 / math.pi
    rms_qmc, rms_random = [], []
    for m in (4, 6, 8, 10):
        x, y = _pair(256, 1 << m, pair=1)
        rms_qmc.append(np.sqrt(np.mean((f(x, y).mean(axis=1) - exact) ** 2)))
        u = np_rng.random((2, 256, 1 << m))
        rms_random.append(np.sqrt(np.mean((f(u[0], u[1]).mean(axis=1) - exact) ** 2)))
    slope_qmc = np.polyfit(np.log([16, 64, 256, 1024]), np.log(rms_qmc), 1)[0]
    slope_random = np.polyfit(np.log([16, 64, 256, 1024]), np.log(rms_random), 1)[0]
    assert slope_qmc < -1.2 and abs(slope_random + 0.5) < 0.15, (slope_qmc, slope_random)
    assert rms_qmc[-1] < 0.02 * rms_random[-1]


def test_qmc_rejects_bad_arguments():
    seeds = qmc.pixel_seed(mi.UInt32(0), 0)
    with pytest.raises(ValueError, match="pair must be an integer >= 0"):
        qmc.sample_pair(seeds, mi.UInt32(0), -1)
    with pytest.raises(ValueError, match="dimensions must be an integer in"):
        qmc.sample_pair(seeds, mi.UInt32(0), 0, (0, qmc.MAX_DIMENSION))
    with pytest.raises(ValueError, match="bits must be an integer in"):
        qmc.sample_pair(seeds, mi.UInt32(0), 0, bits=33)
    with pytest.raises(ValueError, match="seed must be an integer"):
        qmc.pixel_seed(mi.UInt32(0), -1)
    qmc.pixel_seed(mi.UInt32(0), np.int64(5))       # NumPy integers are integers
    # a frozen render passes its seed as a kernel input: the same hash as the integer's
    assert np.array_equal(np.array(qmc.pixel_seed(mi.UInt32(7), mi.UInt32(5))),
                          np.array(qmc.pixel_seed(mi.UInt32(7), 5)))


# ------------------------------------------------------------------------------------------
#  Environment sampling
# ------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def sky():
    return procedural.Sky(sun_direction=SUN)


@pytest.fixture(scope="module")
def big_sun():
    """A sky whose sun (6° radius) the 4 × 4 supersampling of a bake into small maps sees."""
    return procedural.Sky(sun_direction=SUN, sun_angular_radius=6.0)


def _small_cube(sky):
    """A 6×8² sky cube with a black −Y face (cells without density)."""
    cube = procedural.bake(CubeMap, (6, 8, 8, 3), sky)
    faces = np.array(cube.data)
    faces[3] = 0
    return CubeMap(faces)


def _rotated_latlong(sky):
    rotation = mi.ScalarTransform4f().rotate(list(np.array([0.3, 1, 0.2]) / np.sqrt(1.13)), 40)
    return procedural.bake(LatLongMap, (12, 24, 3), sky, to_world=rotation)


def _uniform_pairs(count, seed):
    """Independent uniform pairs (NumPy's PCG64: the χ² tests need i.i.d. samples)."""
    u = np.random.default_rng(seed).random((2, count), dtype=np.float32)
    return mi.Float(u[0]), mi.Float(u[1])


def _sphere_quadrature(sampler, n_theta=1024, seed=0):
    """Σ pdf·Δω over an (cos θ, φ) midpoint grid, randomly rotated against the map's grid."""
    rotation = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))[0]
    z = (np.arange(n_theta) + 0.5) / n_theta * 2 - 1
    phi = (np.arange(2 * n_theta) + 0.5) / (2 * n_theta) * 2 * np.pi
    zz, pp = np.meshgrid(z, phi, indexing="ij")
    r = np.sqrt(1 - zz ** 2)
    d = np.stack([r * np.cos(pp), r * np.sin(pp), zz], -1).reshape(-1, 3) @ rotation.T
    pdf = np.array(sampler.pdf(mi.Vector3f(*d.T.astype(np.float32))), dtype=np.float64)
    return pdf.sum() * (2.0 / n_theta) * (np.pi / n_theta)


@pytest.mark.parametrize("kind", ["cube", "latlong", "sphere"])
def test_environment_pdf_integrates_to_one(big_sun, kind):
    env = {"cube": lambda: _small_cube(big_sun), "latlong": lambda: _rotated_latlong(big_sun),
           "sphere": lambda: procedural.bake(SphereMap, (16, 16, 3), big_sun)}[kind]()
    sampler = EnvironmentSampler(env, subdivision=2, cube_resolution=8)
    # the quadrature's own error comes from grid cells cut by cell edges: about 1e-3 on a
    # grid half as fine, 2e-4 on this one (two grid rotations each)
    assert _sphere_quadrature(sampler) == pytest.approx(1.0, abs=3e-3)
    assert np.array(sampler.sun_probability)[0] > 0.2         # the sky has a sun


def _cube_bins(d, bins_per_face):
    face, s, t = cube_face_uv(d)
    face, s, t = np.array(face), np.array(s), np.array(t)
    col = np.minimum((s * bins_per_face).astype(int), bins_per_face - 1)
    row = np.minimum((t * bins_per_face).astype(int), bins_per_face - 1)
    return (face * bins_per_face + row) * bins_per_face + col


def _cube_bin_probabilities(sampler, bins_per_face):
    """∫ pdf dω over each (s, t) bin: pdf·dω = pmf·(kN)² ds dt is constant on a bin inside
    one cell, so the centre value times the bin's exact Jacobian-weighted area is exact."""
    index = np.arange(6 * bins_per_face ** 2)
    face, within = index // bins_per_face ** 2, index % bins_per_face ** 2
    s = (within % bins_per_face + 0.5) / bins_per_face
    t = (within // bins_per_face + 0.5) / bins_per_face
    d = np.array(cube_direction(mi.UInt32(face), mi.Float(s), mi.Float(t)), dtype=np.float64)
    r2 = np.sum(d ** 2, axis=0)
    unit = d / np.sqrt(r2)
    pdf = np.array(sampler.pdf(mi.Vector3f(*unit.astype(np.float32))), dtype=np.float64)
    return pdf * 4.0 / bins_per_face ** 2 / r2 ** 1.5


def _latlong_bins(height, width, k):
    """The documented cell grid of a lat-long map, each cell cut in 2 × 2 (u, cos θ) bins:
    the cos θ edges (top, middle, bottom) of every cell row, and the number of bin columns."""
    j = np.arange(height)[:, None]
    top, bottom = np.clip(j - 0.5, 0, height - 1), np.clip(j + 0.5, 0, height - 1)
    edges = (top + (bottom - top) * np.arange(k + 1)[None, :] / k) * np.pi / (height - 1)
    z_top, z_bottom = np.cos(edges[:, :-1]).ravel(), np.cos(edges[:, 1:]).ravel()
    z_mid = 0.5 * (z_top + z_bottom)
    z_edges = np.stack([z_top, z_mid, z_bottom], 1)       # 2 bins per cell row
    return z_edges, 2 * k * width


def test_environment_samples_follow_pdf_chi2_cube(big_sun):
    env = _small_cube(big_sun)
    sampler = EnvironmentSampler(env, subdivision=2)
    count = 1 << 21
    d, pdf = sampler.sample(*_uniform_pairs(count, 7))
    assert np.all(np.array(pdf) > 0)
    bins = 2 * 2 * 8         # 2 × 2 bins per cell of a k = 2 grid
    observed = np.bincount(_cube_bins(d, bins), minlength=6 * bins ** 2)
    probability = _cube_bin_probabilities(sampler, bins)
    assert probability.sum() == pytest.approx(1.0, abs=1e-5)
    # the black face: only its rim, where the seamless filter reaches the next face, is lit
    black_face = observed[3 * bins ** 2:4 * bins ** 2].reshape(bins, bins)
    assert black_face.sum() > 0 and black_face[2:-2, 2:-2].sum() == 0
    assert chi2_test(observed, count * probability) > ALPHA
    # the density a sample reports is the density pdf() gives its direction
    reported, evaluated = np.array(pdf), np.array(sampler.pdf(d))
    assert np.mean(np.abs(reported / evaluated - 1) > 1e-4) < 1e-4


def test_sky_technique_pdf_and_samples_chi2(big_sun):
    """The sky technique (:func:`sky_sampler`) of a rotated lat-long map: the world-frame cube
    grid of SKY_RESOLUTION² faces whatever the map, no density in the cells whose centre
    lies in the sun (the one holding the sun's centre among them), a pdf that integrates to 1
    and that its samples follow (χ² on 2 × 2 bins per cell)."""
    env = _rotated_latlong(big_sun)
    sampler = sky_sampler(env)
    assert sampler is sky_sampler(env)                       # cached with the map's data
    assert isinstance(sampler, SkySampler) and sampler.cells.rows == 6 * SKY_RESOLUTION
    # the general sampler's distribution with sun_fraction 0 on the same world-frame grid,
    # up to float32 rounding (the two store the same pmf: float64 sums, float32 tables)
    general = EnvironmentSampler(env, 0.0, SUN_THRESHOLD, 1, SKY_RESOLUTION, False)
    probe = mi.Vector3f(*np.random.default_rng(3).normal(size=(3, 4096)).astype(np.float32))
    probe = dr.normalize(probe)
    assert np.allclose(np.array(sampler.pdf(probe)), np.array(general.pdf(probe)),
                       rtol=1e-5, atol=0)
    # the quadrature's own error (cells cut by its grid), as in the test of the map grids
    assert _sphere_quadrature(sampler) == pytest.approx(1.0, abs=3e-3)
    sun = np.asarray(env.to_world) @ (np.asarray(SUN) / np.linalg.norm(SUN))   # world frame
    assert float(np.array(sampler.pdf(mi.Vector3f(*map(float, sun))))[0]) == 0.0
    count = 1 << 21
    d, pdf = sampler.sample(*_uniform_pairs(count, 13))
    assert np.all(np.array(pdf) > 0)
    bins = 2 * SKY_RESOLUTION
    observed = np.bincount(_cube_bins(d, bins), minlength=6 * bins ** 2)
    probability = _cube_bin_probabilities(sampler, bins)
    assert probability.sum() == pytest.approx(1.0, abs=1e-5)
    assert chi2_test(observed, count * probability) > ALPHA


def test_environment_samples_follow_pdf_chi2_latlong(big_sun):
    env = _rotated_latlong(big_sun)
    k = 2
    sampler = EnvironmentSampler(env, subdivision=k)
    count = 1 << 21
    d, pdf = sampler.sample(*_uniform_pairs(count, 11))
    local = np.asarray(env.to_world).T @ np.array(d, dtype=np.float64)
    z_edges, n_cols = _latlong_bins(12, 24, k)
    u = np.mod(np.arctan2(local[0], -local[2]) / (2 * np.pi), 1.0)
    col = np.minimum((u * n_cols).astype(int), n_cols - 1)
    bin_edges = np.concatenate([z_edges[:, :2].ravel(), [-1.0]])     # decreasing cos θ
    row = np.clip(np.searchsorted(-bin_edges, -local[1], side="right") - 1, 0,
                  2 * z_edges.shape[0] - 1)
    observed = np.bincount(row * n_cols + col, minlength=2 * z_edges.shape[0] * n_cols)
    # expected: the pdf at each bin's centre × the bin's solid angle (pdf is constant there)
    z_lo, z_hi = bin_edges[1:], bin_edges[:-1]
    zc = 0.5 * (z_lo + z_hi)
    uc = (np.arange(n_cols) + 0.5) / n_cols
    zz, uu = np.meshgrid(zc, uc, indexing="ij")
    rr = np.sqrt(np.maximum(1 - zz ** 2, 0))
    centre = np.stack([np.sin(2 * np.pi * uu) * rr, zz, -np.cos(2 * np.pi * uu) * rr], -1)
    world = centre.reshape(-1, 3) @ np.asarray(env.to_world).T
    pdf_c = np.array(sampler.pdf(mi.Vector3f(*world.T.astype(np.float32))), dtype=np.float64)
    omega = np.repeat((z_hi - z_lo), n_cols) * (2 * np.pi / n_cols)
    probability = pdf_c * omega
    assert probability.sum() == pytest.approx(1.0, abs=1e-4)
    assert chi2_test(observed, count * probability) > ALPHA


def test_sky_technique_of_a_map_that_is_all_sun():
    """A black map with one bright texel (nearest filtering: no bilinear rim around it) has
    a bright set and no sky: the sky technique's power is 0, it samples nothing (pdf 0) and
    gives density 0 everywhere, and a rough conductor under it samples the bright set
    alone."""
    from diffenv.render.sampled import prepare_sampled_lighting
    from diffenv.scene import Camera, Material, Scene, SceneObject
    data = np.zeros((6, 8, 8, 3), np.float32)
    data[4, 3, 3] = 1e3
    env = CubeMap(data, filter="nearest")
    sky = SkySampler(env)
    assert sky.power == 0.0
    d, pdf = sky.sample(*_uniform_pairs(256, 5))
    assert np.all(np.array(pdf) == 0)
    assert np.all(np.array(sky.pdf(dr.normalize(mi.Vector3f(*np.random.default_rng(2).normal(
        size=(3, 256)).astype(np.float32))))) == 0)
    scene = Scene([Camera(width=4, height=4)],
                  [SceneObject("sphere", Material("rough_mirror", alpha=0.2))], environment=env)
    lighting = prepare_sampled_lighting(scene)
    assert len(lighting.lights) == 1 and lighting.sky is None


def test_environment_sampler_edge_cases(big_sun):
    black = EnvironmentSampler(CubeMap(np.zeros((6, 2, 2, 3), np.float32)))
    d, pdf = black.sample(mi.Float(0.3), mi.Float(0.6))
    assert np.array(pdf)[0] == 0 and np.array(black.pdf(mi.Vector3f(0, 1, 0)))[0] == 0
    # a constant map has no sun: the uniform density 1/4π everywhere
    uniform = EnvironmentSampler(LatLongMap(np.ones((8, 16, 1), np.float32)))
    assert np.array(uniform.sun_probability)[0] == 0
    d, pdf = uniform.sample(*_uniform_pairs(1000, 2))
    assert np.allclose(np.array(pdf), 1 / (4 * np.pi), rtol=1e-3)
    with pytest.raises(TypeError, match="env must be an EnvironmentMap"):
        EnvironmentSampler(np.ones((6, 2, 2, 3)))
    with pytest.raises(ValueError, match="sun_fraction must be a finite number in"):
        EnvironmentSampler(_small_cube(big_sun), sun_fraction=1.5)
    with pytest.raises(ValueError, match="subdivision must be an integer >= 1"):
        EnvironmentSampler(_small_cube(big_sun), subdivision=0)


@pytest.mark.parametrize("kind", ["cube", "latlong"])
def test_samplers_read_only_inside_their_tables(big_sun, kind, capfd):
    """Sampling and evaluating both samplers, the grid's first cell included (its
    predecessor's index, −1, wraps to 2³² − 1 if a gather is not masked), under Dr.Jit's
    debug mode, which reports every out-of-bounds gather on stderr."""
    env = _small_cube(big_sun) if kind == "cube" else procedural.bake(LatLongMap, (12, 24, 3),
                                                                      big_sun)
    previous = dr.flag(dr.JitFlag.Debug)
    dr.set_flag(dr.JitFlag.Debug, True)
    try:
        for sampler in (EnvironmentSampler(env, sun_fraction=0.3), BrightSampler(env)):
            first = sampler.cells.direction(mi.UInt32(0), mi.UInt32(0), mi.Float(0.5),
                                            mi.Float(0.5))[0]
            d, pdf = sampler.sample(*_uniform_pairs(1 << 12, 11))
            dr.eval(sampler.pdf(first), sampler.pdf(d), pdf)
    finally:
        dr.set_flag(dr.JitFlag.Debug, previous)
    assert "out-of-bounds" not in capfd.readouterr().err


@pytest.mark.parametrize("kind", ["cube", "latlong"])
def test_pdfs_of_degenerate_directions_are_zero_and_read_in_bounds(big_sun, kind):
    """NaN, infinite and zero directions (a background lane's normal gives them) on active
    and inactive lanes: every pdf is 0 or finite, and no index leaves its table (a float to
    integer conversion of a NaN is undefined: unclamped, it read far outside and crashed)."""
    env = _small_cube(big_sun) if kind == "cube" else procedural.bake(LatLongMap, (12, 24, 3),
                                                                      big_sun)
    bad = mi.Vector3f(mi.Float([np.nan, np.inf, 0.0, -np.inf, 1.0]),
                      mi.Float([0.0, 0.0, 0.0, np.nan, 0.0]),
                      mi.Float([1.0, 0.0, 0.0, 0.0, 0.0]))
    for sampler in (EnvironmentSampler(env), BrightSampler(env)):
        for active in (True, mi.Bool([False, True, True, False, True])):
            pdf = np.array(sampler.pdf(bad, active))
            # the bright set's pdf is for unit directions: a zero vector is not one
            zero = [0, 1, 3] if isinstance(sampler, BrightSampler) else [0, 1, 2, 3]
            assert np.all(np.isfinite(pdf)) and np.all(pdf[zero] == 0), (type(sampler), pdf)


def test_guided_cdf_search_is_the_inverse_cdf(np_rng):
    """The guide-table search returns the first entry above u, the same as a search over the
    whole table, for a table with equal, tiny, zero-width and dominant entries, and for u at
    the entries themselves and at the bin boundaries."""
    from diffenv.sampling.guided import GuidedCdf
    weights = np.concatenate([np.full(50, 1e-7), [0.0, 0.0], np_rng.random(300), [40.0],
                              np.full(7, 1e-6)]).astype(np.float64)
    cdf = (np.cumsum(weights) / weights.sum()).astype(np.float32)
    table = GuidedCdf(mi.Float(cdf))
    u = np.concatenate([np_rng.random(20000), cdf[:-1], np.arange(table.bins) / table.bins,
                        [0.0, np.nextafter(np.float32(1), np.float32(0))]]).astype(np.float32)
    found = np.array(table.search(mi.Float(u)))
    expected = np.minimum(np.searchsorted(cdf, u, side="right"), len(cdf) - 1)
    assert np.array_equal(found, expected)
    assert table.steps <= 9        # the dominant entry holds most bins; the tiny ones crowd


def test_environment_sampler_cache_and_build_time(sky):
    cube = procedural.bake(CubeMap, (6, 64, 64, 3), sky)
    first = environment_sampler(cube)
    assert bright_sampler(cube) is bright_sampler(cube)       # one cache, per kind
    assert environment_sampler(cube) is first
    cube.data = mi.TensorXf(np.array(cube.data) * 2)          # a new tensor: rebuilt
    second = environment_sampler(cube)
    assert second is not first
    data = cube.data
    data += 1.0                                               # in place: new variable index
    assert environment_sampler(cube) is not second
    times = []
    for _ in range(3):
        start = time.perf_counter()
        sampler = EnvironmentSampler(cube)
        dr.eval(sampler.power)
        dr.sync_thread()
        times.append(time.perf_counter() - start)
    assert sorted(times)[1] < 0.25, times          # the brief: ≪ 0.5 s for 6×64² (warm)


# ------------------------------------------------------------------------------------------
#  GGX
# ------------------------------------------------------------------------------------------

def _local(theta_deg, phi_deg=0.0):
    t, p = math.radians(theta_deg), math.radians(phi_deg)
    return mi.Vector3f(math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), math.cos(t))


def test_ggx_matches_mitsuba_roughconductor(np_rng):
    count = 4096
    wi = np_rng.normal(size=(3, count))
    wo = np_rng.normal(size=(3, count))
    wi[2], wo[2] = np.abs(wi[2]), np.abs(wo[2])
    wi, wo = wi / np.linalg.norm(wi, axis=0), wo / np.linalg.norm(wo, axis=0)
    wi, wo = mi.Vector3f(*wi.astype(np.float32)), mi.Vector3f(*wo.astype(np.float32))
    for alpha in (0.05, 0.3, 1.0):
        bsdf = mi.load_dict({"type": "roughconductor", "material": "none",
                             "distribution": "ggx", "alpha": alpha})
        si = dr.zeros(mi.SurfaceInteraction3f, count)
        si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
        si.wi = wi
        ctx = mi.BSDFContext()
        expected = np.array(bsdf.eval(ctx, si, wo))[0]
        expected_pdf = np.array(bsdf.pdf(ctx, si, wo))
        assert np.allclose(np.array(ggx.eval_cos(wi, wo, alpha)), expected, rtol=2e-4,
                           atol=1e-6 * expected.max())
        assert np.allclose(np.array(ggx.reflection_pdf(wi, wo, alpha)), expected_pdf,
                           rtol=2e-4, atol=1e-6 * expected_pdf.max())


@pytest.mark.parametrize("theta, alpha", [(70.0, 0.15), (30.0, 0.5), (0.0, 1.0)])
def test_ggx_samples_follow_pdf_chi2(theta, alpha):
    count = 1 << 20
    wi = _local(theta, 20.0)
    u1, u2 = _uniform_pairs(count, 5)
    wo, weight, valid = ggx.sample_reflection(wi, alpha, u1, u2)
    wo, valid = np.array(wo), np.array(valid)
    n_z, n_phi, sub = 24, 48, 12
    z_bin = np.minimum((wo[2] * n_z).astype(int), n_z - 1)
    phi = np.mod(np.arctan2(wo[1], wo[0]), 2 * np.pi)
    phi_bin = np.minimum((phi / (2 * np.pi) * n_phi).astype(int), n_phi - 1)
    observed = np.bincount((z_bin * n_phi + phi_bin)[valid], minlength=n_z * n_phi)
    # expected: midpoint quadrature of the pdf over each bin (dω = dz dφ)
    z = (np.arange(n_z * sub) + 0.5) / (n_z * sub)
    p = (np.arange(n_phi * sub) + 0.5) / (n_phi * sub) * 2 * np.pi
    zz, pp = np.meshgrid(z, p, indexing="ij")
    rr = np.sqrt(1 - zz ** 2)
    dirs = mi.Vector3f(*np.stack([rr * np.cos(pp), rr * np.sin(pp), zz]).reshape(3, -1)
                       .astype(np.float32))
    pdf = np.array(ggx.reflection_pdf(wi, dirs, alpha), dtype=np.float64)
    cell = pdf.reshape(n_z, sub, n_phi, sub).sum(axis=(1, 3)) * (1 / (n_z * sub)) * \
        (2 * np.pi / (n_phi * sub))
    probability = np.append(cell.ravel(), max(1 - cell.sum(), 0))
    observed = np.append(observed, np.sum(~valid))
    assert chi2_test(observed, count * probability) > ALPHA
    # the weight is f·cos/pdf = G₁(wo) ∈ [0, 1]
    w = np.array(weight)
    assert np.all((w >= 0) & (w <= 1)) and np.all(w[~valid] == 0)


# ------------------------------------------------------------------------------------------
#  The bright set ("the sun")
# ------------------------------------------------------------------------------------------

def _bright_maps(big_sun):
    return {"cube": _small_cube(big_sun), "latlong": _rotated_latlong(big_sun),
            "sphere": procedural.bake(SphereMap, (16, 16, 3), big_sun)}


@pytest.mark.parametrize("kind", ["cube", "latlong", "sphere"])
def test_bright_pdf_integrates_to_one_and_matches_its_samples(big_sun, kind):
    env = _bright_maps(big_sun)[kind]
    bright = BrightSampler(env, cube_resolution=8)
    assert bright.count > 0 and 0.5 < bright.power <= 1.0      # the sun holds most power
    # the quadrature's error: grid cells cut by cell edges, ~1e-3 (as for the whole map)
    assert _sphere_quadrature(bright) == pytest.approx(1.0, abs=3e-3)
    d, pdf = bright.sample(*_uniform_pairs(1 << 16, 3))
    reported, evaluated = np.array(pdf), np.array(bright.pdf(d))
    assert np.all(reported > 0)
    # the density a sample reports is pdf() at its direction (and inside the bounding cap)
    assert np.mean(np.abs(reported / evaluated - 1) > 1e-4) < 1e-3
    # the samples gather at the sun (SUN in the map's own frame, turned by its to_world):
    # its 6° radius plus the bilinear rim of these coarse maps (texels of 11° on the 8² cube
    # faces, 16° on the 12-row lat-long map) hold the most
    sun = np.asarray(getattr(env, "to_world", np.eye(3))) @ (np.array(SUN) / np.linalg.norm(SUN))
    angle = np.degrees(np.arccos(np.clip(sun @ np.array(d), -1, 1)))
    assert np.median(angle) < 12.0 and np.mean(angle < 30.0) > 0.9


def _bilinear_quadrants(corners):
    """Mass of each quadrant (x, y < or ≥ ½) of the bilinear density with corner values
    (v00, v10, v01, v11) of mean 1: ∫∫ over [0, ½]² of (1 − x)(1 − y) is 9/64, of x(1 − y)
    3/64, of xy 1/64. Returns [..., qy, qx]."""
    v00, v10, v01, v11 = corners
    q00 = 9 * v00 + 3 * v10 + 3 * v01 + v11
    q10 = 3 * v00 + 9 * v10 + v01 + 3 * v11
    q01 = 3 * v00 + v10 + 9 * v01 + 3 * v11
    q11 = v00 + 3 * v10 + 3 * v01 + 9 * v11
    return np.stack([np.stack([q00, q10], -1), np.stack([q01, q11], -1)], -2) / 64


def test_bright_samples_follow_their_pmf_chi2(big_sun):
    """Cube grid: each cell's 2 × 2 sub-cells in (s, t) hold the cell's pmf times the
    quadrants' shares of its bilinear density (fu, fv are affine in s, t within a cell)."""
    env = _small_cube(big_sun)
    k = 2
    n = k * 8                                     # cells per face side
    bright = BrightSampler(env, subdivision=k)
    count = 1 << 20
    d, _ = bright.sample(*_uniform_pairs(count, 9))
    bins = 2 * n
    observed = np.bincount(_cube_bins(d, bins), minlength=6 * bins ** 2)
    row, col = np.array(bright._row), np.array(bright._col)
    pmf = np.array(bright._pmf, dtype=np.float64)
    corners = np.array(bright._corners, dtype=np.float64).reshape(-1, 4).T
    assert np.ptp(corners, axis=0).max() > 1          # some cells are far from uniform
    expected = np.zeros((6, bins, bins))
    face, within = row // n, row % n
    shares = pmf[:, None, None] * _bilinear_quadrants(corners)
    for qy in range(2):
        for qx in range(2):
            expected[face, 2 * within + qy, 2 * col + qx] = shares[:, qy, qx]
    expected = expected.ravel()
    assert expected.sum() == pytest.approx(1.0, abs=1e-5)
    assert observed[expected == 0].sum() == 0
    assert chi2_test(observed, count * expected) > ALPHA


@pytest.mark.parametrize("kind", ["cube", "latlong"])
def test_bright_density_follows_the_bilinear_rim(kind):
    """Within a cell the density is ∝ the bilinear lookup's luminance: across a sun's soft
    rim (one texel of 10⁴ among texels of 1) L/p of the samples is nearly constant, where a
    density uniform in each cell (the corners set to 1) lets it vary with the rim."""
    if kind == "cube":
        data = np.ones((6, 8, 8, 3), np.float32)
        data[4, 3, 4] = 1e4
        env = CubeMap(data)
    else:
        data = np.ones((16, 32, 3), np.float32)
        data[6, 11] = 1e4                           # away from the poles
        env = LatLongMap(data)
    bright = BrightSampler(env, subdivision=4)
    d, pdf = bright.sample(*_uniform_pairs(1 << 15, 5))
    luminance = np.array(env.lookup(d), dtype=np.float64).mean(axis=0)
    ratio = luminance / np.array(pdf, dtype=np.float64)
    spread = ratio.std() / ratio.mean()
    bright._corners = dr.full(mi.Float, 1.0, 4 * bright.count)
    d, pdf = bright.sample(*_uniform_pairs(1 << 15, 5))
    uniform = np.array(env.lookup(d), dtype=np.float64).mean(axis=0) / np.array(pdf)
    # bilinear: what is left is the solid-angle Jacobian across a cell (≤ 3 % on these
    # coarse grids), the floor of the corners (1/64 of their mean) and, on the lat-long map,
    # the curvature of θ against cos θ across a cell: well below 10 %; uniform in the cell,
    # L/p follows the rim's bilinear falloff (a spread of order 1)
    assert spread < 0.1
    assert uniform.std() / uniform.mean() > 5 * spread


def test_bright_set_edge_cases(big_sun):
    assert BrightSampler(CubeMap(np.full((6, 4, 4, 3), 2.0, np.float32))).count == 0
    assert BrightSampler(CubeMap(np.zeros((6, 2, 2, 3), np.float32))).count == 0
    one = np.full((6, 8, 8, 3), 0.5, np.float32)
    one[4, 3, 3] = 1e6                       # a single bright texel and its bilinear rim
    bright = BrightSampler(CubeMap(one))
    assert bright.count > 0 and bright.power > 0.99
    # outside the cap around the bright set the pdf is 0 and is not read
    assert np.array(bright.pdf(mi.Vector3f(0, 0, -1)))[0] == 0
    with pytest.raises(TypeError, match="env must be an EnvironmentMap"):
        BrightSampler(np.ones((6, 2, 2, 3)))
    with pytest.raises(ValueError, match="threshold must be"):
        BrightSampler(_small_cube(big_sun), threshold=0)


# ------------------------------------------------------------------------------------------
#  The estimators' lookup (bordered cube faces)
# ------------------------------------------------------------------------------------------

def _edge_directions(np_rng, count):
    d = np_rng.normal(size=(3, count))
    d[:, : count // 4] = np.sign(d[:, : count // 4])                     # cube corners
    d[:, count // 4: count // 2] = np.array([1.0, 1.0, 0.3])[:, None] \
        + 1e-3 * np_rng.normal(size=(3, count // 4))                       # near an edge
    d /= np.linalg.norm(d, axis=0)
    return mi.Vector3f(*d.astype(np.float32))


@pytest.mark.parametrize("rotated", [False, True])
def test_radiance_is_the_cube_lookup(np_rng, rotated):
    """Bordered faces: the same seamless bilinear function, edges and corners included, to
    float32 rounding of sums of four products (a few ulp of the largest texel)."""
    axis = list(np.array([0.2, 1, 0.3]) / np.linalg.norm([0.2, 1, 0.3]))
    rotation = mi.ScalarTransform4f().rotate(axis, 35) if rotated else None
    env = CubeMap(np_rng.random((6, 8, 8, 3)).astype(np.float32), to_world=rotation)
    d = _edge_directions(np_rng, 1 << 14)
    assert np.allclose(np.array(Radiance(env)(d)), np.array(env.lookup(d, assume_unit=True)),
                       rtol=0, atol=2e-6)
    # zero and non-finite directions and inactive lanes are black, as in env.lookup
    odd = mi.Vector3f([0, np.nan, 1], [0, 0, 0], [0, 0, 0])
    assert np.all(np.array(Radiance(env)(odd, mi.Bool([True, True, False]))) == 0)


def test_radiance_gradients_and_other_maps(np_rng):
    data = mi.TensorXf(np_rng.random((6, 4, 4, 3)).astype(np.float32))
    dr.enable_grad(data)
    env = CubeMap(data)
    d = _edge_directions(np_rng, 4096)
    weights = mi.Color3f(*np_rng.random((3, 4096)).astype(np.float32))
    grads = []
    for lookup in (Radiance(env), lambda x: env.lookup(x, assume_unit=True)):
        dr.backward(dr.sum(dr.sum(lookup(d) * weights)))
        grads.append(np.array(dr.grad(data)))
        dr.clear_grad(data)
    assert np.allclose(grads[0], grads[1], rtol=1e-5, atol=1e-5) and np.abs(grads[0]).max() > 0
    # a grad-enabled map is never cached (its AD graph is consumed by a backward pass)
    assert environment_radiance(env) is not environment_radiance(env)
    plain = CubeMap(np_rng.random((6, 4, 4, 3)).astype(np.float32))
    assert environment_radiance(plain) is environment_radiance(plain)
    for other in (LatLongMap(np_rng.random((8, 16, 3)).astype(np.float32)),
                  CubeMap(np_rng.random((6, 4, 4, 3)).astype(np.float32), filter="nearest")):
        assert not Radiance(other).bordered      # the map's own lookup
        assert np.array_equal(np.array(Radiance(other)(d)),
                              np.array(other.lookup(d, assume_unit=True)))


# ------------------------------------------------------------------------------------------
#  Estimators
# ------------------------------------------------------------------------------------------

def directional_albedo(cos_i, alpha, n=400):
    """∫ f cos dω of the Fresnel-free GGX conductor, by Gauss–Legendre quadrature over the
    half vector in the variable x = tan²θ/(α² + tan²θ), where D(h) cos θ_h dω_h = dx dφ/2π:
    the integrand G₁(wi)G₁(wo)(wi·h)/(cos θ_i cos θ_h) is then smooth."""
    x, wx = np.polynomial.legendre.leggauss(n)
    x, wx = 0.5 * (x + 1), 0.5 * wx
    phi = (np.arange(n) + 0.5) / n * 2 * np.pi
    xx, pp = np.meshgrid(x, phi, indexing="ij")
    tan2 = alpha ** 2 * xx / (1 - xx)
    cos_h = 1 / np.sqrt(1 + tan2)
    sin_h = np.sqrt(1 - cos_h ** 2)
    h = np.stack([sin_h * np.cos(pp), sin_h * np.sin(pp), cos_h], -1)
    wi = np.array([math.sqrt(1 - cos_i ** 2), 0.0, cos_i])
    wi_h = h @ wi
    wo = 2 * wi_h[..., None] * h - wi

    def g1(v):
        tan2_v = (v[..., 0] ** 2 + v[..., 1] ** 2) / v[..., 2] ** 2
        return 2 / (1 + np.sqrt(1 + alpha ** 2 * tan2_v))
    ok = (wi_h > 0) & (wo[..., 2] > 0)
    value = np.where(ok, g1(np.broadcast_to(wi, h.shape)) * g1(np.where(ok[..., None], wo, 1))
                     * wi_h / (cos_i * cos_h), 0)
    return float(np.sum(value * wx[:, None]) / n)


def _pairs(count, per_pixel=256, seed=0):
    """The renderer's sequences: pixels of ``per_pixel`` Sobol points (pair(p, split))."""
    lane = dr.arange(mi.UInt32, count)
    return qmc.PixelSequence(lane // per_pixel, lane % per_pixel, per_pixel, seed).pair


def _mean_and_error(values):
    """Mean and standard error from 64 independent groups of lanes (pixels of 256 Sobol
    samples each are independent of each other, not within)."""
    groups = np.asarray(values, dtype=np.float64).reshape(64, -1).mean(axis=1)
    return groups.mean(), groups.std(ddof=1) / math.sqrt(groups.size)


def _foreign_sun(big_sun):
    """A light technique that has nothing to do with the lit map: MIS must stay unbiased
    whatever the light techniques' densities are (they only move the noise)."""
    return BrightSampler(procedural.bake(CubeMap, (6, 16, 16, 3), big_sun))


def test_directional_albedo_quadrature_is_converged():
    assert directional_albedo(1.0, 1e-3) == pytest.approx(1.0, abs=1e-6)    # a mirror
    assert directional_albedo(0.3, 0.3) == pytest.approx(directional_albedo(0.3, 0.3, 800),
                                                         abs=1e-5)


@pytest.mark.parametrize("cos_i, alpha", [(0.9, 0.05), (0.3, 0.3), (0.5, 0.8), (0.1, 0.5)])
def test_furnace_specular(big_sun, cos_i, alpha):
    """A constant environment reflects its radiance times the directional albedo, with the
    BSDF alone and with MIS against a (foreign) light technique; 5σ of 64 groups."""
    env = CubeMap(np.full((6, 4, 4, 3), 2.0, np.float32))
    v = mi.Vector3f(math.sqrt(1 - cos_i ** 2), 0, cos_i)
    expected = 2.0 * directional_albedo(cos_i, alpha)
    for lights in ((), (_foreign_sun(big_sun),)):
        out = specular_unbiased(env, lights, mi.Vector3f(0, 0, 1), v, alpha, (1.0, 0.5, 0.25),
                                _pairs(1 << 16))
        for channel, colour in zip(out, (1.0, 0.5, 0.25)):
            mean, error = _mean_and_error(np.array(channel))
            assert abs(mean - colour * expected) < 5 * error + 1e-5, (mean, expected, error)


def test_furnace_diffuse_horizon_and_one_sidedness(np_rng, big_sun):
    env = LatLongMap(np.full((8, 16, 3), 1.5, np.float32))
    pairs = _pairs(1 << 16)
    n = np_rng.normal(size=3)
    n = mi.Vector3f(*[float(c) for c in n / np.linalg.norm(n)])
    for lights in ((), (_foreign_sun(big_sun),)):
        mean, error = _mean_and_error(np.array(diffuse_unbiased(env, lights, n, 0.6, pairs).y))
        assert abs(mean - 0.9) < 5 * error + 1e-5
    # with a horizon tilted by β from n (``visible``) only the sky above it lights the
    # surface: the view factor (1 + cos β)/2 of a tilted plane under a uniform hemisphere
    beta = 1.0
    horizon = mi.Vector3f(0, math.sin(beta), math.cos(beta))
    for lights in ((), (_foreign_sun(big_sun),)):
        out = diffuse_unbiased(env, lights, mi.Vector3f(0, 0, 1), 1.0, pairs,
                               visible=lambda d: dr.dot(horizon, d) > 0)
        mean, error = _mean_and_error(np.array(out.x))
        assert abs(mean - 1.5 * (1 + math.cos(beta)) / 2) < 5 * error + 1e-5, (mean, error)
    # a conductor seen from below, and inactive lanes, are black
    below = specular_unbiased(env, (), mi.Vector3f(0, 0, 1), mi.Vector3f(0, 0.6, -0.8), 0.3,
                              1.0, pairs)
    assert np.all(np.array(below) == 0)
    off = diffuse_unbiased(env, (), n, 0.6, pairs, active=False)
    assert np.all(np.array(off) == 0)
    with pytest.raises(ValueError, match="heuristic must be one of"):
        diffuse_unbiased(env, (), n, 0.6, pairs, heuristic="max")
    with pytest.raises(TypeError, match="EnvironmentMap or a lookup callable"):
        diffuse_unbiased(np.ones(3), (), n, 0.6, pairs)
    w = np.array(mis_weight(mi.Float([0, 1, 2, 3]), [mi.Float([1, 0, 2, 1])]))
    assert np.allclose(w, [0, 1, 0.5, 0.9])
    w = np.array(mis_weight(mi.Float([1, 2]), [mi.Float([1, 0]), mi.Float([1, 2])],
                            "balance"))
    assert np.allclose(w, [1 / 3, 0.5])


def _sun_in_the_lobe(big_sun):
    """(``big_sun`` baked into a 6×16² cube, a normal halfway between the sun and +z, the
    view mirrored about it and offset a little): the sun's highlight lies in the lobe."""
    sunlit = procedural.bake(CubeMap, (6, 16, 16, 3), big_sun)
    sun = mi.Vector3f(*[float(c) for c in np.asarray(SUN) / np.linalg.norm(SUN)])
    n = dr.normalize(sun + mi.Vector3f(0, 0, 1))
    v = dr.normalize(2 * dr.dot(n, sun) * n - sun + mi.Vector3f(0.05, 0, 0))
    return sunlit, n, v


@pytest.mark.parametrize("kind", ["specular", "diffuse"])
def test_fewer_light_samples_than_splits_stay_unbiased(big_sun, kind):
    """``light_samples`` < ``splits`` (the weights count each technique's samples): under the
    sun the mean equals that of one light sample per BSDF sample (5σ of both, 64 groups of
    pixels each), and a constant environment gives its exact reflected radiance."""
    sunlit, n, v = _sun_in_the_lobe(big_sun)
    lights = (BrightSampler(sunlit),)

    def shade(env, light_samples):
        pairs = _split_pairs(1 << 14, splits=4)
        if kind == "specular":
            return specular_unbiased(env, lights, n, v, 0.1, 1.0, pairs, splits=4,
                                     light_samples=light_samples).y
        return diffuse_unbiased(env, lights, n, 1.0, pairs, splits=4,
                                light_samples=light_samples).y
    reference, ref_error = _mean_and_error(np.array(shade(sunlit, 4)))
    for light_samples in (1, 2):
        mean, error = _mean_and_error(np.array(shade(sunlit, light_samples)))
        assert abs(mean - reference) < 5 * math.hypot(error, ref_error), (light_samples, mean,
                                                                           reference)
    constant = CubeMap(np.full((6, 4, 4, 3), 2.0, np.float32))
    cos_v = float(dr.dot(n, v)[0])
    expected = 2.0 * (directional_albedo(cos_v, 0.1) if kind == "specular" else 1.0)
    mean, error = _mean_and_error(np.array(shade(constant, 1)))
    assert abs(mean - expected) < 5 * error + 1e-5, (mean, expected, error)
    with pytest.raises(ValueError, match="light_samples must be at most splits"):
        diffuse_unbiased(constant, lights, n, 1.0, _split_pairs(64, 2), splits=2,
                         light_samples=3)


def test_per_technique_light_samples_stay_unbiased(big_sun):
    """One count per light technique (the bright set and the sky technique, unequal: each
    technique's sum is divided by its own count, and the weights, counted by technique,
    still sum to one; Veach §9.2.2): under the sun the mean equals
    that of every technique sampled with each BSDF sample (5σ of both, 64 groups of pixels
    each), a furnace gives its exact reflected radiance, and a count list of the wrong
    length is refused naming the parameter."""
    # a lobe whose highlight holds the sun and whose tail reaches the sky's horizon
    sunlit, n, v = _sun_in_the_lobe(big_sun)
    lights = (BrightSampler(sunlit), SkySampler(sunlit))

    def shade(env, light_samples):
        return specular_unbiased(env, lights, n, v, 0.05, 1.0, _split_pairs(1 << 14, splits=4),
                                 splits=4, light_samples=light_samples).y
    reference, ref_error = _mean_and_error(np.array(shade(sunlit, None)))
    for counts in ((2, 1), (1, 2), (1, 4)):
        mean, error = _mean_and_error(np.array(shade(sunlit, counts)))
        assert abs(mean - reference) < 5 * math.hypot(error, ref_error), (counts, mean,
                                                                           reference)
    constant = CubeMap(np.full((6, 4, 4, 3), 2.0, np.float32))
    expected = 2.0 * directional_albedo(float(dr.dot(n, v)[0]), 0.05)
    mean, error = _mean_and_error(np.array(shade(constant, (2, 1))))
    assert abs(mean - expected) < 5 * error + 1e-5, (mean, expected, error)
    with pytest.raises(ValueError, match="one count per light technique"):
        shade(constant, (2, 1, 1))


def _split_pairs(count, splits, per_pixel=256, seed=0):
    """:func:`_pairs` with ``splits`` points per sample (pair(p, split))."""
    lane = dr.arange(mi.UInt32, count)
    return qmc.PixelSequence(lane // per_pixel, lane % per_pixel, per_pixel, seed, splits).pair


@pytest.mark.parametrize("kind", ["specular", "diffuse"])
def test_normal_gradient_matches_derivative_of_the_mean(big_sun, kind):
    """∂/∂θ of the mean estimate when n tilts by θ: AD (directions detached, f·cos attached)
    against central differences of the mean with common samples, the sun's technique on."""
    env = procedural.bake(LatLongMap, (32, 64, 3), big_sun)
    lights = (BrightSampler(env),)
    pairs = _pairs(1 << 19, per_pixel=1024, seed=3)

    def mean(theta):
        n = mi.Vector3f(dr.sin(theta) * 0.6, dr.sin(theta) * 0.8, dr.cos(theta))
        if kind == "specular":
            out = specular_unbiased(env, lights, n, mi.Vector3f(0, 0, 1), 0.3, 1.0, pairs)
        else:
            out = diffuse_unbiased(env, lights, n, 1.0, pairs)
        return dr.mean(out.y)

    theta = mi.Float(0.5)
    dr.enable_grad(theta)
    dr.backward(mean(theta))
    ad = float(dr.grad(theta)[0])
    h = 0.02
    fd = float((mean(mi.Float(0.5 + h)) - mean(mi.Float(0.5 - h)))[0]) / (2 * h)
    # the FD of the mean with common samples moves samples across the sun's edge, where the
    # MIS weights change: 3 % covers that (measured differences ≤ 1 %)
    assert ad == pytest.approx(fd, rel=0.03), (ad, fd)
