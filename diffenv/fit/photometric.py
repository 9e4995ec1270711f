"""``init="targets"`` for a height map: photometric stereo, then least-squares integration.

A diffuse surface lit by known lights shows, at each pixel, b = Σ_k (ρ/π) E_k (n'·l_k)
(:func:`diffenv.render.shade.shade_lights` without a highlight): linear in the bumped normal
n' wherever every light is clearly in front of or behind the surface, b = a·n' with
a = Σ_k (ρ/π) E_k l_k over the front-facing lights (photometric stereo: Woodham 1980,
"Photometric method for determining surface orientation from multiple images", Optical
Engineering 19(1); three or more light directions fix a normal).

The bump model (:meth:`diffenv.shading.bump.HeightMap.normal`, Mitsuba's ``bumpmap``) is
n' ∝ n − ∇_s d, ∇_s d = d_u T_u + d_v T_v with T_u = (P_v × n)/J, T_v = (n × P_u)/J,
J = n·(P_u × P_v), and (d_u, d_v) the scaled height's derivatives. To first order in the
tilt (the normalisation of n − ∇_s d changes b by |∇_s d|²/2: 0.2 % for a 3.5° bump),

    d_u (a·T_u) + d_v (a·T_v) = a·n − b,

one equation per pixel and target, linear in the derivatives *at the pixel's own surface
point*, so pixels of one cell with different unperturbed normals (a coarse map) and targets
of different cameras pool without error. A sample at continuous texel coordinates (x, y)
in the cell between texel centres (i, j) … (i + 1, j + 1) sees the derivative of the
bilinear interpolant there; each cell's two unknowns are solved by least squares over its
samples, and cells whose equations leave a direction free (condition above
:data:`MAX_CONDITION`) get none. The cell's mean bilinear derivative is the mean of the two
rows' (columns') forward differences, and heights are the least-squares fit of those
differences on the map's periodic grid (it wraps, like the lookups), solved in the Fourier
domain where every cell counts (Frankot & Chellappa 1988, "A method for enforcing
integrability in shape from shading algorithms", IEEE PAMI 10(4)) and, with only the solved
cells counted and a weak membrane filling the rest, by conjugate gradients preconditioned
with that Fourier solve. Heights are fixed up to a constant: the result has mean 0.

What is left to the fit: pixel footprints average the shading (a pixel wider than the
bumps sees their mean), steep tilts (the first-order model), and the lights' terminators
(a pixel whose unperturbed normal has a light within :data:`GRAZING_COSINE` of its horizon
is left out of that target: a bump there can turn n'·l either way).
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from ..render.camera import primary_rays
from ..render.intersect import trace, uses_closed_form
from ..render.lights import incident_light, light_rotation
from ..scene import lit_by_environment, lit_by_lights
from ..shading.bump import HeightMap, shading_normal

__all__ = ["GRAZING_COSINE", "MAX_CONDITION", "MEMBRANE", "photometric_heights",
           "photometric_slopes"]

#: A pixel whose unperturbed normal is within this cosine of a light's horizon is left out:
#: a bump there can turn the light's n'·l either way (the equation is not linear).
GRAZING_COSINE = 0.2
#: Weight of the membrane term (|∇h|², per unit of the data term's weight) that fills the
#: cells without a solution; small, so that it does not bend the solved ones.
MEMBRANE = 1e-3
#: Conjugate-gradient iterations of the integration, at most.
CG_ITERATIONS = 200
#: A cell whose 2 × 2 normal equations have a condition number above this (the lights it
#: was seen under all lie in one plane with its normal) gets no slope.
MAX_CONDITION = 1e3


def _bump_of(scene, name: str) -> tuple[HeightMap, int]:
    """The height map ``name`` of ``scene`` and its object's index."""
    if name == "environment":
        raise ValueError(f"photometric_heights(): {name!r} is not a bump map parameter "
                         f"('objects.<i>.bump')")
    bump, index = scene.locate_parameter(name)
    if not isinstance(bump, HeightMap):
        raise ValueError(f"photometric_heights(): {name!r} is a {type(bump).__name__}, "
                         f"photometric stereo initialises height maps")
    return bump, index


def photometric_heights(scene, name: str, views) -> np.ndarray:
    """The height map data (shape of the map's data) that photometric stereo on ``views``
    (:class:`diffenv.fit.targets.View`) gives for the bump map ``name`` of ``scene``
    (module docstring).

    Raises:
        ValueError: ``name`` is not a height map, or its object is not diffuse under lights.
    """
    d_u, d_v, solved = photometric_slopes(scene, name, views)
    bump, _ = _bump_of(scene, name)
    return _integrate(d_u, d_v, solved, float(bump.scale)).reshape(
        tuple(bump.shape)).astype(np.float32)


def photometric_slopes(scene, name: str, views) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per cell between texel centres of the height map ``name`` ([H, W], cell (j, i) between
    texels (j, i) and (j + 1, i + 1), wrapped): the scaled height's derivatives (d_u, d_v)
    that photometric stereo on ``views`` gives, and the mask of cells it solved (module
    docstring; the others are 0). Checks as :func:`photometric_heights`."""
    bump, index = _bump_of(scene, name)
    material = scene.objects[index].material
    if material.kind != "diffuse" or not lit_by_lights(material) or lit_by_environment(material):
        raise ValueError(f"photometric_heights(): object {index} is {material.kind!r} lit by "
                         f"{getattr(material, 'lit_by', 'lights')!r}; init 'targets' for a "
                         f"height map needs a diffuse object lit only by lights")
    height, width = int(bump.shape[0]), int(bump.shape[1])
    sums = _CellSums(height * width)
    closed_form = uses_closed_form(scene.objects)
    albedo = tuple(float(c) for c in material.color)
    samples = {}            # per camera: its pixels' surface points (targets share cameras)
    for number, view in enumerate(views):
        lit = scene if view.lights is None else scene.replace(lights=view.lights)
        if not lit.lights:
            raise ValueError(f"photometric_heights(): target {number} is lit by no light; "
                             f"init 'targets' for a height map needs the lights of every "
                             f"target (Target.lights or the scene's)")
        if view.camera not in samples:
            samples[view.camera] = _CameraSamples.of(scene, view.camera, index, closed_form,
                                                     height, width)
        _add_view(sums, samples[view.camera], lit, view, albedo)
    d_u, d_v, solved = sums.derivatives()
    if not solved.any():
        raise ValueError(f"photometric_heights(): no target pixel sees object {index} with "
                         f"every light clear of its horizon; init 'targets' has nothing to "
                         f"start {name!r} from")
    return (d_u.reshape(height, width), d_v.reshape(height, width),
            solved.reshape(height, width))


class _CellSums:
    """Per cell of the height map, the normal equations of its two unknowns (d_u, d_v)."""

    def __init__(self, cells: int):
        self.sums = [dr.zeros(mi.Float, cells) for _ in range(5)]   # uu uv vv, ru rv

    def add(self, cell: mi.UInt32, c_u: mi.Float, c_v: mi.Float, residual: mi.Float,
            active: mi.Bool):
        for target, value in zip(self.sums, (c_u * c_u, c_u * c_v, c_v * c_v,
                                             c_u * residual, c_v * residual)):
            dr.scatter_add(target, value, cell, active)

    def derivatives(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(d_u, d_v, solved) per cell by least squares; 0 where a cell's equations leave a
        direction free (fewer than two independent ones: condition above MAX_CONDITION)."""
        uu, uv, vv, ru, rv = (np.asarray(x, dtype=np.float64) for x in self.sums)
        trace = uu + vv
        determinant = uu * vv - uv * uv
        # the smaller eigenvalue of the 2 × 2 system against its trace
        small = 0.5 * (trace - np.sqrt(np.maximum(trace * trace - 4 * determinant, 0)))
        solved = (trace > 0) & (small > trace / MAX_CONDITION)
        safe = np.where(solved, determinant, 1.0)
        d_u = np.where(solved, (vv * ru - uv * rv) / safe, 0.0)
        d_v = np.where(solved, (uu * rv - uv * ru) / safe, 0.0)
        return d_u, d_v, solved


@dataclass(frozen=True)
class _CameraSamples:
    """What a camera's pixel centres see of the bump-mapped object, whatever the lights: the
    surface points, unperturbed normals, the bump model's T_u and T_v (module docstring), the
    cells the points lie in, and the pixels that count."""

    p: mi.Point3f
    n: mi.Vector3f
    t_u: mi.Vector3f
    t_v: mi.Vector3f
    cell: mi.UInt32
    active: mi.Bool

    @classmethod
    def of(cls, scene, camera_index: int, index: int, closed_form: bool, height: int,
           width: int) -> "_CameraSamples":
        camera = scene.camera(camera_index)
        ray = primary_rays(camera, 1, 0, jitter=False)
        hits = trace(scene, ray, closed_form)
        si = hits.si
        active = mi.Bool(hits.masks[index]) & _inside(scene, camera, index, closed_form)
        n = shading_normal(si)
        active &= dr.dot(n, ray.d) < 0          # the side the bump model's normal is on
        # ∇_s d = d_u T_u + d_v T_v (HeightMap.normal)
        dp_du, dp_dv = mi.Vector3f(si.dp_du), mi.Vector3f(si.dp_dv)
        jacobian = dr.dot(n, dr.cross(dp_du, dp_dv))
        active &= dr.isfinite(jacobian) & (dr.abs(jacobian) > 0)
        inv_jacobian = dr.rcp(dr.select(active, jacobian, 1))
        # the cell between texel centres the sample lies in (module docstring), wrapped
        x = dr.floor(si.uv.x * width - 0.5)
        y = dr.floor(si.uv.y * height - 0.5)
        col = mi.UInt32(x - dr.floor(x / width) * width) % width
        row = mi.UInt32(y - dr.floor(y / height) * height) % height
        active &= dr.isfinite(si.uv.x) & dr.isfinite(si.uv.y)
        samples = cls(mi.Point3f(si.p), n, dr.cross(dp_dv, n) * inv_jacobian,
                      dr.cross(n, dp_du) * inv_jacobian, row * width + col, active)
        dr.eval(samples.p, samples.n, samples.t_u, samples.t_v, samples.cell, samples.active)
        return samples


def _add_view(sums: _CellSums, samples: _CameraSamples, scene, view, albedo: tuple) -> None:
    """One target's equations (module docstring) into ``sums``; ``scene`` has its lights."""
    # a new mask each time: `&=` on the camera's own would narrow it for the next target
    n, active = samples.n, samples.active
    rotation = light_rotation(view.light_angle)
    a = mi.Vector3f(0.0)
    for light in scene.lights:
        l, irradiance = incident_light(light, samples.p, rotation)
        cosine = dr.dot(n, l)
        active = active & (dr.abs(cosine) > GRAZING_COSINE)
        # b is the mean of the three channels: so is e (ρ_c E_c summed, over 3π)
        e = (albedo[0] * irradiance.x + albedo[1] * irradiance.y
             + albedo[2] * irradiance.z) * (1 / (3 * dr.pi))
        a += dr.select(cosine > 0, e * l, 0)
    # one lane per pixel (not dr.width(n): a plane's normal is a single broadcast value)
    pixels = dr.arange(mi.UInt32, dr.width(samples.cell))
    target = view.target
    b = (dr.gather(mi.Float, target, 3 * pixels) + dr.gather(mi.Float, target, 3 * pixels + 1)
         + dr.gather(mi.Float, target, 3 * pixels + 2)) * (1.0 / 3.0)
    if view.mask is not None:
        active = active & (dr.gather(mi.Float, view.mask, 3 * pixels) > 0)
    # b ≈ a·n − d_u a·T_u − d_v a·T_v
    sums.add(samples.cell, dr.dot(a, samples.t_u), dr.dot(a, samples.t_v), dr.dot(a, n) - b,
             active)


def _inside(scene, camera, index: int, closed_form: bool) -> mi.Bool:
    """Pixels whose 2 × 2 stratum centres all hit object ``index``: a target pixel on a
    silhouette averages the object with what lies behind it, which the equation at the
    pixel's centre does not model."""
    corners = trace(scene, primary_rays(camera, 4, 0, jitter=False), closed_form).masks[index]
    count = dr.block_sum(mi.Float(dr.select(corners, 1.0, 0.0)), 4)
    return count > 3.5


def _integrate(d_u: np.ndarray, d_v: np.ndarray, solved: np.ndarray, scale: float
               ) -> np.ndarray:
    """Heights (data units, mean 0) whose cell-mean bilinear derivatives best fit d_u, d_v
    (per unit of u and v, scaled heights) on the solved cells, by least squares on the
    periodic grid (module docstring), with a membrane term of weight :data:`MEMBRANE` that
    fills the other cells smoothly; preconditioned conjugate gradients, the unweighted
    problem's Fourier-domain inverse as the preconditioner."""
    height, width = solved.shape
    weight = solved.astype(np.float64)
    # per texel step of the data: d_du = Δx·W·scale (HeightMap.gradient)
    gx, gy = d_u / (width * scale), d_v / (height * scale)
    # real fields: half spectra (rfft2 along the columns' axis)
    wx = np.exp(2j * np.pi * np.fft.rfftfreq(width))[None, :]
    wy = np.exp(2j * np.pi * np.fft.fftfreq(height))[:, None]
    # cell (j, i) → forward difference in x averaged over rows j and j + 1, and y likewise
    sx, sy = (wx - 1) * (1 + wy) / 2, (wy - 1) * (1 + wx) / 2
    membrane = MEMBRANE * (np.abs(wx - 1) ** 2 + np.abs(wy - 1) ** 2)

    def forward(field):
        return np.fft.rfft2(field)

    def inverse_of(spectrum):
        return np.fft.irfft2(spectrum, s=(height, width))

    def adjoint_sum(fx, fy):
        """Sxᵀ fx + Syᵀ fy, as a spectrum."""
        return np.conj(sx) * forward(fx) + np.conj(sy) * forward(fy)

    def normal_operator(h):
        spectrum = forward(h)
        return inverse_of(adjoint_sum(weight * inverse_of(sx * spectrum),
                                      weight * inverse_of(sy * spectrum))
                          + membrane * spectrum)

    inverse = np.abs(sx) ** 2 + np.abs(sy) ** 2 + membrane
    inverse = np.where(inverse > 1e-12, 1 / np.where(inverse > 1e-12, inverse, 1), 0)

    def precondition(r):
        return inverse_of(inverse * forward(r))

    rhs = inverse_of(adjoint_sum(weight * gx, weight * gy))
    h = np.zeros((height, width))
    r = rhs - normal_operator(h)
    z = precondition(r)
    p = z
    rz = np.sum(r * z)
    tolerance = 1e-10 * max(np.sum(rhs * precondition(rhs)), 1e-300)
    for _ in range(CG_ITERATIONS):
        if rz <= tolerance:
            break
        q = normal_operator(p)
        step = rz / np.sum(p * q)
        h += step * p
        r -= step * q
        z = precondition(r)
        rz_next = np.sum(r * z)
        p = z + (rz_next / rz) * p
        rz = rz_next
    return h - h.mean()
