"""Numerical stability on stiff and extreme cases (issue 6): the cases, and a report.

    python -m experiments.stability [-o experiments/results/stability.md]

Each case builds its extreme inputs, evaluates diffenv in float32 and an independent float64
numpy reference where one exists, and returns a :class:`CaseResult`: the largest error against
the reference (``max_error``, with the ``tolerance`` it must stay under and why), whether every
forward value is finite, whether every gradient (texels and/or directions) is finite, and, where
the function is smooth at the probed points, the largest mismatch between automatic
differentiation and central finite differences (``fd_error`` vs ``fd_tolerance``).
tests/test_stability.py runs every case and asserts on these numbers; this script prints them as
a table and writes it as markdown with :func:`diffenv.io.atomic_write`.

Conventions the references rely on (each stated in, and tested by, the module it checks):
the OpenGL cube table and the X > Y > Z tie rule (diffenv/maps/cube.py, conventions.md §1.1–1.2);
GL_SPHERE_MAP texgen with (s, t) = (½, 0) at r = (0, 0, −1) (diffenv/maps/sphere.py, §2.1);
Mitsuba's lat-long u = atan2(x, −z)/2π (texel-centred, repeat) and v = acos(y)/π (align-corners,
clamp) (diffenv/maps/latlong.py, §3.2); the equal-area cylinder rows t = (1 − y)/2
(diffenv/maps/cylinder.py); the surface-gradient bump normal n' = normalize(n − ∇_s d) with
Mitsuba's bilinear height derivative (diffenv/shading/bump.py, §5); the textbook dielectric
Fresnel equations (Hecht, *Optics*, §4.6).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import diffenv  # noqa: F401  (selects the variant)
import drjit as dr
import mitsuba as mi
import numpy as np

from diffenv.io import atomic_write
from diffenv.maps import CubeMap, CylinderMap, LatLongMap, SphereMap
from diffenv.maps import _sampling
from diffenv.maps.sphere import SINGULAR_ST, sphere_st
from diffenv.shading import optics
from diffenv.shading.bump import HeightMap, NormalMap
from diffenv.testing import texel_gradients

RESULT = Path(__file__).resolve().parent / "results" / "stability.md"
SEED = 6


@dataclass
class CaseResult:
    """One row of the stability table."""

    name: str
    max_error: float            # vs the float64 reference (nan: no reference for this case)
    tolerance: float
    finite: bool                # every forward value finite
    grad_finite: bool           # every gradient finite
    fd_error: float = float("nan")     # max |AD − FD| / max(1, |FD|) where smooth
    fd_tolerance: float = float("nan")
    note: str = ""

    @property
    def passed(self) -> bool:
        ok = self.finite and self.grad_finite
        if not math.isnan(self.max_error):
            ok &= self.max_error <= self.tolerance
        if not math.isnan(self.fd_error):
            ok &= self.fd_error <= self.fd_tolerance
        return bool(ok)


# ------------------------------------------------------------------------------------------
#  Helpers
# ------------------------------------------------------------------------------------------

def _np(x) -> np.ndarray:
    """A Dr.Jit vector/colour as a float64 [N, 3] (or [N]) numpy array."""
    a = np.asarray(x, dtype=np.float64)
    return a.T if a.ndim == 2 else a


def _vec(d: np.ndarray) -> mi.Vector3f:
    return mi.Vector3f(np.ascontiguousarray(np.asarray(d, np.float32).T))


def _finite(*arrays) -> bool:
    return all(bool(np.all(np.isfinite(np.asarray(a, dtype=np.float64)))) for a in arrays)


def direction_gradients(f: Callable[[mi.Vector3f], mi.Color3f], d: np.ndarray,
                        delta: np.ndarray, h: float | None = None):
    """Forward-mode AD of sum_channels f(d) along ``delta`` per lane, and (if ``h``) central FD.

    Returns ``(ad, fd)`` as float64 arrays [N] (``fd`` is None without ``h``).
    """
    x = _vec(d)
    dr.enable_grad(x)
    y = f(x)
    objective = y.x + y.y + y.z
    dr.set_grad(x, _vec(delta))
    dr.forward_to(objective)
    ad = _np(dr.grad(objective))
    if h is None:
        return ad, None

    def value(p):
        c = f(_vec(p))
        return _np(c.x + c.y + c.z)

    fd = (value(d + h * delta) - value(d - h * delta)) / (2 * h)
    return ad, fd


def _fd_error(ad, fd) -> float:
    ad, fd = np.asarray(ad, np.float64), np.asarray(fd, np.float64)
    return float(np.max(np.abs(ad - fd) / np.maximum(1.0, np.abs(fd))))


def bilinear_reference(grid: np.ndarray, x: np.ndarray, y: np.ndarray, wrap_x: str,
                       wrap_y: str) -> np.ndarray:
    """float64 bilinear sample of grid [H, W, C] at texel coordinates (x, y) (centre of texel
    (j, i) at (i, j)), repeat or clamp per axis — diffenv/maps/_sampling.py's definition."""
    grid = np.asarray(grid, np.float64)
    h, w = grid.shape[:2]

    def wrap(i, n, mode):
        return np.mod(i, n) if mode == "repeat" else np.clip(i, 0, n - 1)

    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    c0, c1 = wrap(x0, w, wrap_x).astype(int), wrap(x0 + 1, w, wrap_x).astype(int)
    r0, r1 = wrap(y0, h, wrap_y).astype(int), wrap(y0 + 1, h, wrap_y).astype(int)
    top = grid[r0, c0] * (1 - fx) + grid[r0, c1] * fx
    bottom = grid[r1, c0] * (1 - fx) + grid[r1, c1] * fx
    return top * (1 - fy) + bottom * fy


def _unit64(d: np.ndarray) -> np.ndarray:
    """float64 unit vectors of the float32-rounded inputs (the values diffenv actually sees)."""
    d = np.asarray(np.asarray(d, np.float32), np.float64)
    scale = np.max(np.abs(d), axis=1, keepdims=True)
    d = d / scale
    return d / np.linalg.norm(d, axis=1, keepdims=True)


# ---- float64 references of the maps ------------------------------------------------------

def cube_face_reference(d: np.ndarray):
    """GL Table 3.23 with the X > Y > Z tie rule (float64): (face, s, t)."""
    d = np.asarray(d, np.float64)
    x, y, z = d.T
    ax, ay, az = np.abs(d).T
    pick_z = az > np.maximum(ax, ay)
    pick_y = ~pick_z & (ay > ax)
    pick_x = ~(pick_z | pick_y)
    face = np.where(pick_x, np.where(x >= 0, 0, 1),
                    np.where(pick_y, np.where(y >= 0, 2, 3), np.where(z >= 0, 4, 5)))
    table = {0: (-z, -y, ax), 1: (z, -y, ax), 2: (x, z, ay), 3: (x, -z, ay),
             4: (x, -y, az), 5: (-x, -y, az)}
    sc, tc, ma = np.zeros_like(x), np.zeros_like(x), np.ones_like(x)
    for f, (a, b, m) in table.items():
        sel = face == f
        sc[sel], tc[sel], ma[sel] = a[sel], b[sel], m[sel]
    return face, (sc / ma + 1) / 2, (tc / ma + 1) / 2


def cube_nearest_reference(faces: np.ndarray, d: np.ndarray) -> np.ndarray:
    n = faces.shape[1]
    face, s, t = cube_face_reference(d)
    col = np.clip(np.floor(s * n), 0, n - 1).astype(int)
    row = np.clip(np.floor(t * n), 0, n - 1).astype(int)
    return np.asarray(faces, np.float64)[face, row, col]


def cube_interior_reference(faces: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Bilinear within one face; the probed directions must keep all taps on their face."""
    n = faces.shape[1]
    face, s, t = cube_face_reference(d)
    x, y = s * n - 0.5, t * n - 0.5
    if not (np.all(x >= 0) and np.all(x <= n - 1) and np.all(y >= 0) and np.all(y <= n - 1)):
        raise ValueError("cube_interior_reference(): a probe's taps leave its face")
    out = np.empty((len(d), faces.shape[-1]))
    for f in range(6):
        sel = face == f
        if np.any(sel):
            out[sel] = bilinear_reference(faces[f], x[sel], y[sel], "clamp", "clamp")
    return out


def cube_corner_reference(faces: np.ndarray, corner: np.ndarray) -> np.ndarray:
    """Seamless bilinear exactly at a cube corner: the mean of the three texels meeting there
    (GL spec's recommended corner rule, conventions.md §1.3)."""
    n = faces.shape[1]
    total = 0.0
    for axis in range(3):
        # the corner seen from the face whose major axis is `axis` (no tie rule needed)
        d = np.array(corner, np.float64)
        d[axis] *= 1 + 1e-9
        face, s, t = cube_face_reference(d[None])
        col = min(int(np.floor(s[0] * n)), n - 1)
        row = min(int(np.floor(t[0] * n)), n - 1)
        total = total + np.asarray(faces, np.float64)[face[0], row, col]
    return total / 3


def azimuthal_reference(data: np.ndarray, d: np.ndarray, kind: str,
                        taps_max: bool = False) -> np.ndarray:
    """Lat-long (Mitsuba envmap) or cylinder bilinear lookup, float64 (or, with
    ``taps_max``, the largest of the four texels it mixes)."""
    h, w = data.shape[:2]
    u = _unit64(d)
    # on the polar axis Dr.Jit's (and Mitsuba's) atan2(±0, ±0) is 0, numpy's atan2(0, −0) is π
    axis = (u[:, 0] == 0) & (u[:, 2] == 0)
    phi = np.where(axis, 0.0, np.arctan2(u[:, 0], -u[:, 2])) / (2 * np.pi)
    x = (phi - np.floor(phi)) * w - 0.5
    if kind == "latlong":
        y = np.arccos(np.clip(u[:, 1], -1, 1)) / np.pi * (h - 1)
    else:
        y = (1 - u[:, 1]) * 0.5 * h - 0.5
    if taps_max:
        return np.max([bilinear_reference(data, np.floor(x) + i, np.floor(y) + j, "repeat",
                                          "clamp") for i in (0, 1) for j in (0, 1)], axis=0)
    return bilinear_reference(data, x, y, "repeat", "clamp")


def sphere_st_reference(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r = _unit64(d)
    m = 2 * np.sqrt(r[:, 0] ** 2 + r[:, 1] ** 2 + (r[:, 2] + 1) ** 2)
    singular = m == 0
    m = np.where(singular, 1, m)
    s = np.where(singular, SINGULAR_ST[0], r[:, 0] / m + 0.5)
    t = np.where(singular, SINGULAR_ST[1], r[:, 1] / m + 0.5)
    return s, t


def height_gradient_reference(heights: np.ndarray, uv: np.ndarray, scale: float):
    """(d_u, d_v) of the bilinear height interpolant (Mitsuba's eval_1_grad), float64."""
    h, w = heights.shape
    f = np.asarray(heights, np.float64)
    x, y = uv[:, 0] * w - 0.5, uv[:, 1] * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    wx, wy = x - x0, y - y0
    c0, c1 = np.mod(x0, w).astype(int), np.mod(x0 + 1, w).astype(int)
    r0, r1 = np.mod(y0, h).astype(int), np.mod(y0 + 1, h).astype(int)
    f00, f10, f01, f11 = f[r0, c0], f[r0, c1], f[r1, c0], f[r1, c1]
    d_du = ((1 - wy) * (f10 - f00) + wy * (f11 - f01)) * w * scale
    d_dv = ((1 - wx) * (f01 - f00) + wx * (f11 - f10)) * h * scale
    return d_du, d_dv


def bump_normal_reference(n, dp_du, dp_dv, d_du, d_dv) -> np.ndarray:
    """n' = normalize(n − [d_u (P_v × n) + d_v (n × P_u)] / J), J = n·(P_u × P_v)."""
    n, dp_du, dp_dv = (np.asarray(a, np.float64) for a in (n, dp_du, dp_dv))
    jac = np.sum(n * np.cross(dp_du, dp_dv), axis=1, keepdims=True)
    grad = (d_du[:, None] * np.cross(dp_dv, n) + d_dv[:, None] * np.cross(n, dp_du)) / jac
    v = n - grad
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def fresnel_reference(cos_i: np.ndarray, eta: float) -> np.ndarray:
    """Unpolarised dielectric Fresnel (Hecht §4.6) for cos_i = −d·n of an outward normal and
    eta = n_inside/n_outside (cos_i < 0: leaving the medium)."""
    cos_i = np.asarray(cos_i, np.float64)
    eta_rel = np.where(cos_i >= 0, eta, 1 / eta)          # n_t / n_i
    c = np.abs(cos_i)
    sin_t2 = (1 - c ** 2) / eta_rel ** 2
    cos_t = np.sqrt(np.maximum(1 - sin_t2, 0))
    rs = (c - eta_rel * cos_t) / (c + eta_rel * cos_t)
    rp = (eta_rel * c - cos_t) / (eta_rel * c + cos_t)
    return np.where(sin_t2 >= 1, 1.0, 0.5 * (rs ** 2 + rp ** 2))


def _surface(n, dp_du, dp_dv, uv) -> mi.SurfaceInteraction3f:
    """A surface interaction holding only what the bump maps read."""
    si = dr.zeros(mi.SurfaceInteraction3f)
    si.n = _vec(n)
    si.sh_frame.n = _vec(n)
    si.dp_du, si.dp_dv = _vec(dp_du), _vec(dp_dv)
    si.uv = mi.Point2f(np.ascontiguousarray(np.asarray(uv, np.float32).T))
    return si


def _rng() -> np.random.Generator:
    return np.random.default_rng(SEED)


def _random_unit(rng, count) -> np.ndarray:
    d = rng.normal(size=(count, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


# ------------------------------------------------------------------------------------------
#  Cube maps
# ------------------------------------------------------------------------------------------

def case_cube_edges_corners() -> CaseResult:
    """Every edge and corner direction (|x| = |y| = |z| and |x| = |y| > |z| ...), both signs,
    nearest (tie rule X > Y > Z) and seamless linear at the 8 corners (mean of 3 texels)."""
    rng = _rng()
    faces = rng.random((6, 4, 4, 3)).astype(np.float32)
    grid = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)
                     if (a, b, c) != (0, 0, 0)], np.float64)
    ties = np.concatenate([grid, grid * np.array([1, 1, 0.5]), grid * np.array([0.5, 1, 1]),
                           grid * np.array([1, 0.5, 1]), grid * 1e-30, grid * 1e30])
    nearest = CubeMap(faces, filter="nearest")
    error = np.max(np.abs(_np(nearest.lookup(_vec(ties))) - cube_nearest_reference(faces, ties)))

    linear = CubeMap(faces)
    corners = grid[np.all(grid != 0, axis=1)]
    value = _np(linear.lookup(_vec(corners)))
    reference = np.stack([cube_corner_reference(faces, c) for c in corners])
    error = max(error, float(np.max(np.abs(value - reference))))

    rows = [0, 15, 16 * 3 * 6 - 1]          # a corner texel of +X, and of -Z
    ad, fd = texel_gradients(lambda t: CubeMap(t).lookup(_vec(corners)).x, faces, rows)
    # perturb relative to each probe's size: the derivative of a 1e-30-long direction is ~1e30
    ad_d, _ = direction_gradients(linear.lookup, ties,
                                  np.abs(ties).max(1, keepdims=True) * [0.3, -0.7, 0.5])
    # exact gathers (nearest) and a mean of three float32 texels: 2 ulp of values ≤ 1
    return CaseResult("cube: edges and corners, tie rule", error, 3e-7, _finite(value),
                      _finite(ad, ad_d), _fd_error(ad, fd), 1e-3,
                      "nearest exact; linear corner = mean of 3 texels")


def case_cube_extreme_components() -> CaseResult:
    """One huge and two tiny components, denormals, vectors of length 1e38 and 1e-38."""
    rng = _rng()
    faces = rng.random((6, 4, 4, 3)).astype(np.float32)
    d = np.array([[1e30, 1e-30, -1e-30], [-1e30, 1e-30, 1e-30], [1e-30, 1e30, -1e-30],
                  [1e-30, -1e30, 1e-30], [1e-30, 1e-30, 1e30], [-1e-30, 1e-30, -1e30],
                  [1e-40, 3e-41, -2e-41], [2e-41, -1e-40, 4e-41], [3e38, 1e38, -2e38],
                  [0.3e-38, 0.5e-38, -0.2e-38], [1.0, 1e-45, -1e-45]])
    env = CubeMap(faces)
    value = _np(env.lookup(_vec(d)))
    error = float(np.max(np.abs(value - cube_interior_reference(faces, _unit64(d)))))
    ad, fd = texel_gradients(lambda t: CubeMap(t).lookup(_vec(d)).x, faces, [0, 5 * 48 + 20])
    delta = np.abs(d) * 1e-3          # a relative perturbation keeps the scale of each probe
    ad_d, _ = direction_gradients(env.lookup, d, delta)
    # bilinear weights from float32 s,t: a few ulp of s times N = 4 on values ≤ 1
    return CaseResult("cube: huge/tiny/denormal components, |d| 1e-38..1e38", error, 1e-6,
                      _finite(value), _finite(ad, ad_d), _fd_error(ad, fd), 1e-3)


def case_cube_face_sizes() -> CaseResult:
    """1×1 faces (the seed's room) and 2048² faces: values against float64 references; a
    lookup's texel gradients sum to 1 (bilinear weights) even at the 2048² cube's corner."""
    rng = _rng()
    room = CubeMap.from_colors()
    d = _random_unit(rng, 2000)
    colors = np.asarray(room.faces(), np.float64)
    error = float(np.max(np.abs(_np(room.lookup(_vec(d))) - cube_nearest_reference(colors, d))))
    room_linear = CubeMap(colors.astype(np.float32))
    v1 = _np(room_linear.lookup(_vec(d)))
    ad1, fd1 = texel_gradients(lambda t: CubeMap(t).lookup(_vec(d[:50])).y, colors, [1, 4, 7])

    n = 2048
    big = rng.random((6, n, n, 1), dtype=np.float32)
    face, s, t = cube_face_reference(d)
    inside = (s * n >= 1) & (s * n <= n - 1) & (t * n >= 1) & (t * n <= n - 1)
    env = CubeMap(big)
    value = _np(env.lookup(_vec(d[inside])))
    error = max(error, float(np.max(np.abs(value[:, 0] - cube_interior_reference(
        big, d[inside])[:, 0]))))
    tensor = mi.TensorXf(big)
    dr.enable_grad(tensor)
    probes = np.array([[1.0, 1.0, 1.0], [1.0, 0.9999, -0.3], [1.0, 0.0, 0.0]])
    total = []
    for probe in probes:
        looked = CubeMap(tensor).lookup(_vec(probe[None]))
        dr.backward(looked.x)
        total.append(float(dr.sum(dr.grad(tensor).array)[0]))
        dr.set_grad(tensor, 0)
    # float32 s·2048 is off by ≲ 2.4e-4 texel (one ulp of 2048): bilinear values move by
    # that fraction of a texel difference (≤ 1)
    error = max(error, float(np.max(np.abs(np.array(total) - 1.0))))
    return CaseResult("cube: 1x1 faces and 2048^2 faces", error, 5e-4,
                      _finite(v1, value), _finite(ad1, total), _fd_error(ad1, fd1), 1e-3,
                      "2048^2: gradient of one lookup sums to 1")


# ------------------------------------------------------------------------------------------
#  Sphere, lat-long and cylinder maps
# ------------------------------------------------------------------------------------------

def case_sphere_singular() -> CaseResult:
    """r = (0, 0, −1) exactly and its neighbourhood 1 + r_z = 1e-2 .. 1e-14, several azimuths."""
    rng = _rng()
    angles = np.array([0.3, 1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7])
    azimuth = np.linspace(0, 2 * np.pi, 7, endpoint=False)
    a, b = np.meshgrid(angles, azimuth)
    d = np.stack([np.sin(a) * np.cos(b), np.sin(a) * np.sin(b), -np.cos(a)], -1).reshape(-1, 3)
    d = np.concatenate([d, [[0, 0, -1], [0, 0, -1e30], [1e-20, 0, -1], [0, -1e-30, -1]]])
    unit, _ = _sampling.unit_direction(_vec(d))
    s, t = sphere_st(unit)
    s_ref, t_ref = sphere_st_reference(d)
    error = float(max(np.max(np.abs(_np(s) - s_ref)), np.max(np.abs(_np(t) - t_ref))))
    data = rng.random((32, 32, 3)).astype(np.float32)
    env = SphereMap(data)
    value = _np(env.lookup(_vec(d)))
    ad, fd = texel_gradients(lambda x: SphereMap(x).lookup(_vec(d)).x, data, [0, 16 * 32 * 3])
    delta = np.tile([1e-3, 2e-3, 0.0], (len(d), 1))
    ad_d, _ = direction_gradients(env.lookup, d, delta)
    smooth = d[:7 * 8].reshape(7, 8, 3)[:, :2].reshape(-1, 3)        # 1 + r_z ≥ 5e-3
    ad_s, fd_s = direction_gradients(lambda x: mi.Color3f(sphere_st(
        _sampling.unit_direction(x)[0])[0]), smooth, np.tile([0.0, 1.0, 0.0], (len(smooth), 1)),
        h=1e-4)
    # (s, t) on the rim is set by the azimuth, well conditioned: a few float32 ulp
    return CaseResult("sphere map: r = (0,0,-1) and 1 + r_z -> 0", error, 2e-6,
                      _finite(value, s, t), _finite(ad, ad_d), _fd_error(ad_s, fd_s) +
                      _fd_error(ad, fd), 2e-2, "FD of s(r) where 1 + r_z >= 5e-3")


def _azimuthal_case(cls, kind: str) -> CaseResult:
    rng = _rng()
    data = rng.random((8, 16, 3)).astype(np.float32)
    env = cls(data)
    eps = np.array([1e-2, 1e-4, 1e-7, 1e-20])
    seam = np.concatenate([np.stack([s * eps, np.full(4, y), -np.ones(4)], -1)
                           for s in (1, -1) for y in (0.0, 0.4, -0.9)])
    poles = np.array([[0, 1, 0], [0, -1, 0], [1e-20, 1, 0], [0, -1, 1e-20], [1e-4, 1, 1e-4],
                      [-1e-4, -1, 1e-4], [0, 1e30, 0], [0, 0, -1], [0, 0, 1]])
    d = np.concatenate([seam, poles])
    value = _np(env.lookup(_vec(d)))
    error = float(np.max(np.abs(value - azimuthal_reference(data, d, kind))))
    ad, fd = texel_gradients(lambda x: cls(x).lookup(_vec(d)).x, data, [0, 45, 15 * 3, 7 * 48])
    ad_d, _ = direction_gradients(env.lookup, d, np.tile([1.0, 1.0, 1.0], (len(d), 1)))
    # the seam crossed from both sides: u wraps, the bilinear cell [W-1, 0] is one linear piece
    across = np.array([[0.0, 0.0, -1.0], [0.0, 0.4, -1.0], [0.0, -0.9, -1.0]])
    ad_s, fd_s = direction_gradients(env.lookup, across, np.tile([1.0, 0, 0], (3, 1)), h=1e-3)
    # atan2 in float32: ~1e-7 rad times W/2π texels, on values ≤ 1. Lat-long rows use
    # acos(y) (as Mitsuba's envmap): near y = ±1 float32 y rounds to ±1 for |θ| < 3.5e-4
    # (sqrt of 2 ulp), so θ is off by up to 3.5e-4 rad = 7.7e-4 texel for H = 8.
    tolerance = 1e-3 if kind == "latlong" else 2e-6
    note = "acos(y) near the poles limits lat-long rows to ~3.5e-4 rad" if kind == "latlong" \
        else ""
    return CaseResult(f"{kind}: poles and the u = 0 seam from both sides", error, tolerance,
                      _finite(value), _finite(ad, ad_d), max(_fd_error(ad, fd),
                                                             _fd_error(ad_s, fd_s)), 2e-2, note)


def case_latlong_poles_seam() -> CaseResult:
    """Lat-long: ±Y poles (exactly and 1e-20 off), the u = 0 seam at ε = ±1e-2 .. ±1e-20."""
    return _azimuthal_case(LatLongMap, "latlong")


def case_cylinder_poles_seam() -> CaseResult:
    """Cylinder: the same probes."""
    return _azimuthal_case(CylinderMap, "cylinder")


# ------------------------------------------------------------------------------------------
#  Invalid input, grazing views, TIR
# ------------------------------------------------------------------------------------------

BAD = np.array([[0, 0, 0], [np.nan, 0, 1], [np.inf, 0, 0], [-np.inf, 1, 0], [0, np.nan, np.nan],
                [np.inf, -np.inf, np.inf], [-0.0, -0.0, -0.0]])


def case_invalid_directions() -> CaseResult:
    """Zero, NaN and ±Inf directions into every map: black (the documented contract), with
    finite texel and direction gradients."""
    rng = _rng()
    maps = [(CubeMap, (6, 4, 4, 3)), (LatLongMap, (8, 16, 3)), (CylinderMap, (8, 16, 3)),
            (SphereMap, (8, 8, 3))]
    error, finite, grads = 0.0, True, True
    for cls, shape in maps:
        data = rng.random(shape).astype(np.float32)
        value = _np(cls(data).lookup(_vec(BAD)))
        error = max(error, float(np.max(np.abs(value))))
        finite &= _finite(value)
        ad, _ = texel_gradients(lambda x: cls(x).lookup(_vec(BAD)).x, data, [0, 1])
        tensor = mi.TensorXf(data)
        dr.enable_grad(tensor)
        looked = cls(tensor).lookup(_vec(BAD))
        dr.backward(looked.x + looked.y + looked.z)
        ad_d, _ = direction_gradients(cls(data).lookup, BAD, np.ones_like(BAD))
        grads &= _finite(ad, dr.grad(tensor).array, ad_d) and \
            float(dr.sum(dr.abs(dr.grad(tensor).array))[0]) == 0
    return CaseResult("zero / NaN / Inf directions (all maps)", error, 0.0, finite, grads,
                      note="black, no gradient")


def case_invalid_normals() -> CaseResult:
    """Zero, NaN and ±Inf normals into reflection, refraction, Fresnel and both bump maps:
    finite radiance and unit normals (invalid normals shade as (0, 0, 1), bump.py)."""
    rng = _rng()
    env = LatLongMap(rng.random((8, 16, 3)).astype(np.float32))
    d = np.tile([0.3, -0.2, -1.0], (len(BAD), 1))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n = _vec(BAD)
    reflected = env.lookup(optics.reflect(_vec(d), n))
    transmitted, _ = optics.refract(_vec(d), n, 1.5)
    fresnel = optics.fresnel_dielectric(-dr.dot(_vec(d), n), 1.5)
    refracted = env.lookup(transmitted)
    uv = rng.random((len(BAD), 2))
    si = _surface(BAD, BAD, BAD[::-1], uv)
    heights = HeightMap(rng.random((8, 8)).astype(np.float32), scale=0.1)
    normals = NormalMap(rng.random((8, 8, 3)).astype(np.float32))
    bumped, mapped = _np(heights.normal(si)), _np(normals.normal(si))
    norm_error = float(max(np.max(np.abs(np.linalg.norm(bumped, axis=1) - 1)),
                           np.max(np.abs(np.linalg.norm(mapped, axis=1) - 1))))
    tensor = mi.TensorXf(rng.random((8, 8)).astype(np.float32))
    dr.enable_grad(tensor)
    out = HeightMap(tensor, 0.1).normal(si)
    dr.backward(out.x + out.y + out.z)
    # unit vectors in float32: a few ulp
    return CaseResult("zero / NaN / Inf normals (optics, bump, normal map)", norm_error, 1e-6,
                      _finite(reflected, refracted, fresnel, bumped, mapped),
                      _finite(dr.grad(tensor).array), note="|n'| - 1")


def case_grazing_backfacing() -> CaseResult:
    """N·V = 0 exactly and slightly negative (−1e-7, −1e-4: interpolated normals facing away):
    reflection and Fresnel against float64, finite direction gradients through refraction."""
    cosines = np.array([0.0, -0.0, 1e-7, -1e-7, 1e-4, -1e-4, 1e-2, -1e-2])
    n = np.tile([0.0, 0.0, 1.0], (len(cosines), 1))
    d = np.stack([np.sqrt(1 - cosines ** 2), np.zeros_like(cosines), -cosines], -1)
    r = _np(optics.reflect(_vec(d), _vec(n)))
    d32 = np.asarray(np.asarray(d, np.float32), np.float64)
    r_ref = d32 - 2 * np.sum(d32 * n, 1, keepdims=True) * n
    fresnel = _np(optics.fresnel_dielectric(mi.Float(np.float32(cosines)), 1.5))
    error = float(max(np.max(np.abs(r - r_ref)),
                      np.max(np.abs(fresnel - fresnel_reference(np.float32(cosines), 1.5)))))

    def shade(x):
        t, _ = optics.refract(x, mi.Vector3f(0, 0, 1), 1.5)
        f = optics.fresnel_dielectric(-x.z, 1.5)
        return mi.Color3f(t.x * f, t.y, t.z)

    ad, _ = direction_gradients(shade, d, np.tile([0.0, 0.0, 1.0], (len(d), 1)))
    smooth = np.array([[0.6, 0.0, -0.8], [0.6, 0.0, 0.8]])
    ad_s, fd_s = direction_gradients(shade, smooth, np.tile([0.0, 0.0, 1.0], (2, 1)), h=1e-4)
    # F at grazing: float32 cos of 1e-7 perturbs F by ~1e-6
    return CaseResult("grazing and back-facing views (N.V = 0, < 0)", error, 1e-5,
                      _finite(r, fresnel), _finite(ad), _fd_error(ad_s, fd_s), 1e-2)


def case_tir_critical() -> CaseResult:
    """Leaving glass (η = 1.5) at the critical angle exactly and a few ulp / 1e-4 around it."""
    eta = 1.5
    critical = -math.sqrt(1 - 1 / eta ** 2)
    offsets = np.array([0.0, 1e-7, -1e-7, 1e-6, -1e-6, 1e-4, -1e-4, 1e-2, -1e-2])
    cos_i = np.float32(critical + offsets)
    fresnel = _np(optics.fresnel_dielectric(mi.Float(cos_i), eta))
    reference = fresnel_reference(cos_i, eta)
    # Within the TIR band (cos²θ_t ≤ TIR_COS2_THRESHOLD = 1e-6, optics.py) diffenv returns
    # F = 1 while the exact F is 1 − O(sqrt(1e-6)·…); elsewhere F matches to float32 rounding.
    in_band = (1 - (1 - cos_i.astype(np.float64) ** 2) * eta ** 2) <= optics.TIR_COS2_THRESHOLD
    error = float(np.max(np.abs(fresnel - reference)[~in_band]))
    band_error = float(np.max(np.abs(fresnel - reference)[in_band]))
    sin = np.sqrt(1 - cos_i.astype(np.float64) ** 2)
    d = np.stack([sin, np.zeros_like(sin), -cos_i], -1)       # propagation, n = +z outward

    def shade(x):
        t, _ = optics.refract(x, mi.Vector3f(0, 0, 1), eta)
        f = optics.fresnel_dielectric(-x.z, eta)
        return mi.Color3f(f, t.x, t.z)

    ad, _ = direction_gradients(shade, d, np.tile([1.0, 0.0, 0.0], (len(d), 1)))
    # away from the band, float32 cos θ_t = sqrt(small) amplifies rounding: ~1e-3 near 1e-6
    return CaseResult("TIR at the critical angle", error, 5e-3, _finite(fresnel), _finite(ad),
                      note=f"inside the TIR band |F - F_exact| = {band_error:.2g} (F := 1)")


# ------------------------------------------------------------------------------------------
#  Bump maps
# ------------------------------------------------------------------------------------------

def _plane_frame(count):
    n = np.tile([0.0, 0.0, 1.0], (count, 1))
    return n, np.tile([2.0, 0.0, 0.0], (count, 1)), np.tile([0.0, 2.0, 0.0], (count, 1))


def case_bump_steep() -> CaseResult:
    """Amplitudes where |∇d| is not ≪ 1 (scale up to 1e30: the raw normal n − ∇d overflows
    float32's squared norm): unit normals on n's side, against float64; texel gradients finite,
    matching FD at scale 1."""
    rng = _rng()
    heights = rng.random((16, 16)).astype(np.float32)
    uv = rng.random((200, 2))
    n, du, dv = _plane_frame(len(uv))
    si = _surface(n, du, dv, uv)
    error, values, grads = 0.0, [], []
    for scale in (1.0, 1e3, 1e6, 1e30):
        out = _np(HeightMap(heights, scale=scale).normal(si))
        d_du, d_dv = height_gradient_reference(heights, np.asarray(uv, np.float32), scale)
        error = max(error, float(np.max(np.abs(out - bump_normal_reference(n, du, dv, d_du,
                                                                          d_dv)))))
        values.append(out)
        ad, _ = texel_gradients(lambda t: HeightMap(t, scale=scale).normal(si).x, heights, [0])
        grads.append(ad)
    ad, fd = texel_gradients(lambda t: HeightMap(t, scale=1.0).normal(si).x, heights,
                             [0, 17, 100, 255], h=1e-3)
    # unit normals in float32 (a few ulp); at scale 1e30 the normal lies in the tangent plane
    return CaseResult("bump: |grad d| >> 1 (scale 1 .. 1e30)", error, 1e-5, _finite(*values),
                      _finite(*grads), _fd_error(ad, fd), 2e-2,
                      "n' tilts toward 90 deg, never past it (n.n' = 1/|n - grad d| > 0)")


def case_bump_step_and_sizes() -> CaseResult:
    """A step discontinuity (0 | 1), a 1×1 map (no bumps: n' = n exactly) and a 4096² map
    against float64."""
    rng = _rng()
    step = np.zeros((8, 8), np.float32)
    step[:, 4:] = 1.0
    uv = rng.random((300, 2))
    n, du, dv = _plane_frame(len(uv))
    si = _surface(n, du, dv, uv)
    out = _np(HeightMap(step, scale=0.05).normal(si))
    d_du, d_dv = height_gradient_reference(step, np.asarray(uv, np.float32), 0.05)
    error = float(np.max(np.abs(out - bump_normal_reference(n, du, dv, d_du, d_dv))))
    ad, fd = texel_gradients(lambda t: HeightMap(t, scale=0.05).normal(si).x, step,
                             [3, 4, 12, 60], h=1e-3)
    one = _np(HeightMap(np.full((1, 1), 0.7, np.float32), scale=10.0).normal(si))
    error = max(error, float(np.max(np.abs(one - n))))
    big = rng.random((4096, 4096), dtype=np.float32)
    out_big = _np(HeightMap(big, scale=1e-4).normal(si))
    d_du, d_dv = height_gradient_reference(big, np.asarray(uv, np.float32), 1e-4)
    # 4096²: float32 u·4096 is off by ≲ 5e-4 texel, which can move a lookup into the next
    # cell of a random (non-smooth) map: only the normals inside the same cell are compared
    x = np.asarray(uv, np.float32).astype(np.float64) * 4096 - 0.5
    same_cell = np.all(np.abs(x - np.round(x)) > 1e-3, axis=1)
    error = max(error, float(np.max(np.abs(out_big - bump_normal_reference(
        n, du, dv, d_du, d_dv))[same_cell])))
    # unit normals in float32
    return CaseResult("bump: step edge, 1x1 and 4096^2 height maps", error, 1e-5,
                      _finite(out, one, out_big), _finite(ad), _fd_error(ad, fd), 2e-2)


def case_bump_sphere_poles() -> CaseResult:
    """Degenerate tangents: rays hitting a Mitsuba sphere exactly at its pole (dp_du = 0) and
    1e-6 off it; the bump normal there is the unperturbed normal (bump.py); a full render
    looking at the pole is finite with finite height gradients (both intersectors)."""
    from diffenv.render import render
    from diffenv.scene import Camera, Material, Scene, SceneObject

    rng = _rng()
    sphere = mi.load_dict({"type": "scene", "s": {"type": "sphere"}})
    offsets = np.array([0.0, 1e-6, -1e-6, 1e-3])
    o = np.stack([offsets, np.zeros(4), np.full(4, 4.0)], -1)
    ray = mi.Ray3f(mi.Point3f(np.ascontiguousarray(o.T.astype(np.float32))),
                   mi.Vector3f(0, 0, -1))
    si = sphere.ray_intersect(ray)
    heights = rng.random((16, 16)).astype(np.float32)
    out = _np(HeightMap(heights, scale=0.01).normal(si))
    error = float(np.max(np.abs(out[0] - [0, 0, 1])))
    tensor = mi.TensorXf(heights)
    dr.enable_grad(tensor)
    images, grads = [], []
    for intersector in ("auto", "mitsuba"):
        scene = Scene([Camera(width=9, height=9)], [SceneObject(
            "sphere", Material("mirror"), bump=HeightMap(tensor, 0.01))],
            environment=LatLongMap(rng.random((8, 16, 3)).astype(np.float32)))
        image = render(scene, jitter=False, intersector=intersector)
        dr.backward(dr.sum(image.array))
        images.append(np.array(image))
        grads.append(np.array(dr.grad(tensor)))
        dr.set_grad(tensor, 0)
    # the pole normal is exactly +z up to float32 normalisation
    return CaseResult("bump: degenerate tangents at a sphere's pole", error, 1e-6,
                      _finite(out, *images), _finite(*grads))


# ------------------------------------------------------------------------------------------
#  Radiance range
# ------------------------------------------------------------------------------------------

def case_hdr_range() -> CaseResult:
    """Texels from exactly 0 to 1e6 (log-uniform): relative error of lookups against float64;
    a mirror sphere under that map renders finite, and a squared loss has finite gradients."""
    from diffenv.render import render
    from diffenv.scene import Camera, Material, Scene, SceneObject

    rng = _rng()
    data = (10.0 ** rng.uniform(-6, 6, (16, 32, 3))).astype(np.float32)
    data[rng.random(data.shape) < 0.2] = 0.0
    data[3, 5] = 1e6
    d = _random_unit(rng, 3000)
    value = _np(LatLongMap(data).lookup(_vec(d)))
    reference = azimuthal_reference(data, d, "latlong")
    # relative to the largest of the four taps: float32 bilinear weights carry an absolute
    # error of ~1e-6, which a 1e6 tap next to a 1e-6 tap turns into a large *relative* error
    # of a tiny result; against the taps' scale it is float32 rounding
    taps = azimuthal_reference(data, d, "latlong", taps_max=True)
    error = float(np.max(np.abs(value - reference) / np.maximum(taps, 1e-30)))
    tensor = mi.TensorXf(data)
    dr.enable_grad(tensor)
    scene = Scene([Camera(width=16, height=16)], [SceneObject("sphere", Material("glass"))],
                  environment=LatLongMap(tensor))
    image = render(scene, spp=4)
    loss = dr.sum(dr.square(image.array))            # ~1e12 per pixel: fits float32
    dr.backward(loss)
    # x = u·W − ½ carries ~ulp(W) = 3.8e-6 absolute error (W = 32) and y likewise: times the
    # tap difference (≤ the largest tap), 3e-5 is about 8 such ulp
    return CaseResult("HDR texels 0 .. 1e6", error, 3e-5, _finite(value, image, loss),
                      _finite(dr.grad(tensor).array), note="relative error")


def case_squared_norm_overflow() -> CaseResult:
    """Directions whose squared norm overflows (|d| = 1e20 .. 3e38) or underflows (1e-20 ..
    1e-38) in float32, into every map and into the renderer's light falloff: the lookup equals
    the lookup of the unit direction; a point light 1e20 away gives finite (zero) light."""
    from diffenv.render import render
    from diffenv.scene import Camera, Light, Material, Scene, SceneObject

    rng = _rng()
    unit = _random_unit(rng, 64)
    error, finite = 0.0, True
    for cls, shape in ((CubeMap, (6, 8, 8, 3)), (LatLongMap, (8, 16, 3)),
                       (CylinderMap, (8, 16, 3)), (SphereMap, (8, 8, 3))):
        env = cls(rng.random(shape).astype(np.float32))
        base = _np(env.lookup(_vec(unit)))
        for length in (1e20, 1e30, 3e38, 1e-20, 1e-30, 1e-38):
            value = _np(env.lookup(_vec(unit * length)))
            finite &= _finite(value)
            error = max(error, float(np.max(np.abs(value - base))))
    far = Scene([Camera(width=8, height=8)], [SceneObject("sphere", Material("diffuse"))],
                lights=[Light("point", position=(1e20, 1e20, 1e20), intensity=(1, 1, 1))])
    image = np.array(render(far))
    # float32 normalisation of a rescaled vector differs from that of the unit one by ~1 ulp,
    # which a bilinear lookup turns into ≲ 1e-6 on values ≤ 1
    return CaseResult("float32 overflow/underflow in squared norms", error, 1e-5,
                      finite and _finite(image), True, note="|lookup(k d) - lookup(d)|")


# ------------------------------------------------------------------------------------------
#  Optimisation (diffenv.fit, when present)
# ------------------------------------------------------------------------------------------

def _mirror_sphere_fit_scene(sky: np.ndarray):
    from diffenv.scene import Camera, Material, Scene, SceneObject
    return Scene([Camera(width=16, height=16)], [SceneObject("sphere", Material("mirror"))],
                 environment=LatLongMap(sky))


def case_fit_stiff_sun() -> CaseResult:
    """Issue 5's stiff fit: a sun texel 1e6 × the sky, lr 5 (absurdly high), log and linear
    radiance parameterisations: every parameter and every logged loss stays finite, and the
    texels stay inside the radiance bounds (what keeps them so: diffenv.fit's gradient guard,
    the log parameterisation and the clamp after each step)."""
    from diffenv.fit import fit
    from diffenv.render import render

    sky = np.full((8, 16, 3), 0.2, np.float32)
    sky[2, 5] = 2e5
    target = np.array(render(_mirror_sphere_fit_scene(sky), spp=2))
    finite, inside, notes = True, True, []
    for parameterization in ("log", "linear"):
        scene = _mirror_sphere_fit_scene(np.full_like(sky, 0.5))
        result = fit(scene, [target], iterations=20, lr=5.0, spp=2, log_interval=5,
                     parameterization=parameterization)
        value = np.array(result.params["environment"])
        finite &= bool(np.all(np.isfinite(value)) and np.all(np.isfinite(result.losses)))
        # default radiance_range = (1e-6, 1e12), plus float32 rounding of exp()
        inside &= bool(value.min() >= 0 and value.max() <= 1.0001e12)
        notes.append(f"{parameterization}: loss {result.losses[0]:.2g} -> "
                     f"{result.losses[-1]:.2g}")
    return CaseResult("fit: sun 1e6 x sky, lr 5 (log and linear)", float("nan"), float("nan"),
                      finite and inside, finite, note="; ".join(notes))


def case_fit_long_run() -> CaseResult:
    """float32 accumulation over many iterations: 400 Adam steps of a small, noise-free
    lat-long fit (pixel-centre rays, lr 0.02) stay finite, and the final map is as close to the
    truth as the best map seen along the way (within 10 %): rounding accumulated in Adam's
    moments and in the parameters does not make the fit drift."""
    from diffenv.fit import fit
    from diffenv.render import render

    rng = _rng()
    truth = rng.uniform(0.2, 1.0, (4, 8, 3)).astype(np.float32)
    target = np.array(render(_mirror_sphere_fit_scene(truth), spp=4, jitter=False))
    scene = _mirror_sphere_fit_scene(np.full_like(truth, 0.5))
    errors = []

    def record(progress):
        if progress.iteration % 20:
            return                  # sample the trajectory; each read is a host sync
        value = np.array(progress.params["environment"])
        errors.append(float(np.sqrt(np.mean((value[1:-1] - truth[1:-1]) ** 2))))

    result = fit(scene, [target], iterations=400, lr=0.02, spp=4, jitter=False,
                 log_interval=50, parameterization="linear", callback=record)
    value = np.array(result.params["environment"])
    final = float(np.sqrt(np.mean((value[1:-1] - truth[1:-1]) ** 2)))   # pole rows are unseen
    finite = bool(np.all(np.isfinite(value)) and np.all(np.isfinite(result.losses)))
    best = min(errors) if errors else final
    return CaseResult("fit: 400 iterations, float32 accumulation", final - best,
                      0.1 * max(best, 1e-3) + 1e-4, finite, finite,
                      note=f"RMS texel error {errors[0] if errors else final:.3g} -> {final:.3g}")


def optimisation_cases() -> list[Callable[[], CaseResult]]:
    """The stiff fits of issue 5 (diffenv.fit), run through the same table."""
    return [case_fit_stiff_sun, case_fit_long_run]


CASES: tuple[Callable[[], CaseResult], ...] = (
    case_cube_edges_corners, case_cube_extreme_components, case_cube_face_sizes,
    case_sphere_singular, case_latlong_poles_seam, case_cylinder_poles_seam,
    case_invalid_directions, case_invalid_normals, case_grazing_backfacing, case_tir_critical,
    case_bump_steep, case_bump_step_and_sizes, case_bump_sphere_poles, case_hdr_range,
    case_squared_norm_overflow,
)


def run() -> list[CaseResult]:
    return [case() for case in CASES + tuple(optimisation_cases())]


def _fmt(x: float) -> str:
    return "—" if math.isnan(x) else f"{x:.2g}"


def markdown(results: list[CaseResult]) -> str:
    lines = ["# Numerical stability (issue 6)", "",
             f"Command: `python -m experiments.stability` (variant `{mi.variant()}`, drjit "
             f"{dr.__version__}, mitsuba {mi.__version__}). Errors are against float64 numpy "
             "references; FD = max |AD − central FD| / max(1, |FD|) where the function is "
             "smooth. The checks themselves are tests/test_stability.py.", "",
             "| case | max error | tolerance | finite | gradient finite | AD vs FD | pass | note |",
             "|---|---:|---:|:-:|:-:|---:|:-:|---|"]
    for r in results:
        lines.append(f"| {r.name} | {_fmt(r.max_error)} | {_fmt(r.tolerance)} | "
                     f"{'y' if r.finite else 'n'} | {'y' if r.grad_finite else 'n'} | "
                     f"{_fmt(r.fd_error)} | {'yes' if r.passed else 'NO'} | {r.note} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", default=str(RESULT), help="markdown file to write")
    args = parser.parse_args(argv)
    results = run()
    print(f"{'case':58s} {'max err':>9s} {'finite':>6s} {'grad':>5s} {'AD-FD':>8s}")
    for r in results:
        print(f"{r.name:58s} {_fmt(r.max_error):>9s} {'y' if r.finite else 'n':>6s} "
              f"{'y' if r.grad_finite else 'n':>5s} {_fmt(r.fd_error):>8s}"
              f"{'' if r.passed else '   FAIL'}")
    output = Path(args.output)
    output.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(output) as stream:
        stream.write(markdown(results))
    print(f"wrote {output}")
    return 0 if all(r.passed for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
