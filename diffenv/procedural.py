"""Textures made by code: analytic environments (an HDR sky, an orientation probe, a checker,
a smooth spherical-harmonic field), baking them into environment maps, and height patterns for
bump mapping. Nothing here is downloaded, and every random choice takes a ``seed``.

Conventions
-----------
* Directions are world-frame numpy arrays ``[..., 3]``, **+Y up**, the frame of Mitsuba's
  ``envmap`` lat-long convention (mitsuba3@v3.9.1:src/emitters/envmap.cpp: +Y at row 0, −Z at
  u = 0). They need not be unit length (each function normalises them); zero-length and
  non-finite directions give a defined finite value (that of the vector (0, 0, 0), i.e. the
  horizon value, see :func:`_unit`). Radiance is linear RGB, float64 ``[..., 3]``.
* Angles in parameters are in **degrees**, like the scene files' ``fov`` and ``rotate``.
* Height maps are float32 ``[H, W]`` in Mitsuba's bitmap layout (mitsuba3@v3.9.1:
  src/textures/bitmap.cpp, and issue 3): u along columns, v along rows, row 0 at v = 0,
  texel (row, col) sampled at its centre ``(u, v) = ((col + ½)/W, (row + ½)/H)``. Heights are
  in the height map's own unit (``HeightMap(scale=...)`` converts them to scene units); sizes
  such as ``radius`` are in uv units (1 = the whole texture width or height). Patterns with
  integer frequencies/counts repeat with period 1 in u and v (they tile, and they are seamless
  across a sphere's u = 0/1 seam).
"""

from __future__ import annotations

import inspect
import math

import numpy as np

__all__ = [
    "Sky", "OrientationEnvironment", "CheckerEnvironment", "SmoothEnvironment",
    "ENVIRONMENTS", "environment", "bake",
    "dimples", "sine_waves", "bumps", "bricks", "step", "HEIGHT_PATTERNS", "height_pattern",
    "luminance",
]

#: Rec. 709 / sRGB luminance weights (ITU-R BT.709-6, item 3.2), used for C = 1 bakes and
#: dynamic-range figures.
LUMINANCE_WEIGHTS = np.array([0.2126, 0.7152, 0.0722])


def luminance(rgb: np.ndarray) -> np.ndarray:
    """Rec. 709 luminance of linear RGB ``[..., 3]`` → ``[...]``."""
    return np.asarray(rgb, dtype=np.float64) @ LUMINANCE_WEIGHTS


# ------------------------------------------------------------------------------------------
#  Parameter checks
# ------------------------------------------------------------------------------------------

def _colour(owner: str, name: str, value) -> np.ndarray:
    """A scalar or an RGB triple → float64 [3], finite and >= 0."""
    colour = np.broadcast_to(np.asarray(value, dtype=np.float64), (3,)) \
        if np.ndim(value) == 0 else np.asarray(value, dtype=np.float64)
    if colour.shape != (3,) or not np.all(np.isfinite(colour)) or np.any(colour < 0):
        raise ValueError(f"{owner}: {name} must be a number or an RGB triple, finite and >= 0, "
                         f"got {value!r}")
    return colour.copy()


def _number(owner: str, name: str, value, low: float = -math.inf, high: float = math.inf,
            low_open: bool = False) -> float:
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    if ok:
        value = float(value)
        ok = math.isfinite(value) and (value > low if low_open else value >= low) and value <= high
    if not ok:
        bound = f"{'(' if low_open else '['}{low}, {high}]"
        raise ValueError(f"{owner}: {name} must be a finite number in {bound}, got {value!r}")
    return value


def _integer(owner: str, name: str, value, minimum: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{owner}: {name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _direction(owner: str, name: str, value) -> np.ndarray:
    vector = np.asarray(value, dtype=np.float64)
    length = np.linalg.norm(vector) if vector.shape == (3,) else 0.0
    if vector.shape != (3,) or not np.isfinite(length) or length == 0:
        raise ValueError(f"{owner}: {name} must be a finite, non-zero 3-vector, got {value!r}")
    return vector / length


def _unit(d) -> np.ndarray:
    """Normalise directions [..., 3]; zero and non-finite vectors become (0, 0, 0).

    (0, 0, 0) has y = 0, so every environment gives it its horizon/mid value: a defined,
    finite result rather than NaN.
    """
    d = np.asarray(d, dtype=np.float64)
    if d.shape[-1:] != (3,):
        raise ValueError(f"radiance(): directions must have shape [..., 3], got {list(d.shape)}")
    length = np.linalg.norm(d, axis=-1, keepdims=True)
    good = np.isfinite(length) & (length > 0)
    return np.where(good, d / np.where(good, length, 1.0), 0.0)


def _smoothstep(edge0, edge1, x):
    """Hermite smoothstep (C1): 0 below edge0, 1 above edge1."""
    t = np.clip((x - edge0) / (edge1 - edge0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _angle_between(d: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Angle (radians) between unit vectors ``d`` [..., 3] and ``axis`` [3].

    atan2(|d × a|, d · a) stays accurate near 0, where acos(d · a) loses half its digits — the
    sun's edge is a fraction of a degree wide.
    """
    return np.arctan2(np.linalg.norm(np.cross(d, axis), axis=-1), d @ axis)


# ------------------------------------------------------------------------------------------
#  Environments
# ------------------------------------------------------------------------------------------

class _Environment:
    """Base: an analytic environment is a callable ``radiance(d [..., 3]) -> [..., 3]``."""

    def radiance(self, d) -> np.ndarray:   # pragma: no cover - abstract
        raise NotImplementedError

    def __call__(self, d) -> np.ndarray:
        return self.radiance(d)


class Sky(_Environment):
    """An analytic HDR sky: a smooth zenith–horizon gradient, a ground, and a small, very
    bright sun disk with a soft edge and a faint glow around it.

    Usage::

        sky = Sky(sun_direction=(0.3, 0.5, -0.8))
        sky.radiance(np.array([0.0, 1.0, 0.0]))        # zenith radiance, RGB
        env = bake(LatLongMap, (256, 512, 3), sky)     # a lat-long map of it

    Model (per RGB channel, d unit, y = d_y, γ = angle between d and the sun):

    * sky (y > 0): ``horizon + (zenith − horizon) · y^(1/2)``; the square root keeps the
      horizon band bright and the gradient smooth (C1 for y > 0) like a clear sky.
    * ground (y < 0): ``ground``, blended into the horizon colour over
      ``y ∈ [−horizon_blur, 0]`` with a smoothstep, so the horizon is continuous.
    * glow: ``sun_radiance · glow · exp(−γ / glow_width)`` (a stand-in for forward scattering).
    * sun: ``sun_radiance`` inside ``γ < sun_angular_radius``, falling to 0 with a smoothstep
      over an edge of width ``sun_edge · sun_angular_radius`` centred on the rim (a limb
      without a jump, so bilinear lookups and finite differences see a continuous function).

    With the defaults the sun is 2·10⁴ and the darkest direction (the ground) about 0.1:
    a dynamic range of ~2·10⁵ (:meth:`dynamic_range` measures it), above the 10⁴ issue 2 asks
    for. Sun radiance above 65504 would overflow a half-float EXR; :mod:`diffenv.io` writes
    float32.

    Args:
        sun_direction (3-vector): direction *towards* the sun (normalised), default 35° above
            the horizon, towards −Z and +X (u ≈ 0.06 in a lat-long map).
        sun_radiance (float | RGB): radiance of the sun disk.
        sun_angular_radius (float): radius of the disk in degrees (> 0; the real sun is
            0.27°; the default 2° spans several texels of a 256-row lat-long map).
        sun_edge (float): width of the soft rim as a fraction of the radius, in (0, 1].
        zenith, horizon, ground (float | RGB): sky colours (radiance) at the zenith, at the
            horizon and below it.
        glow (float): glow radiance relative to the sun at γ = 0 (>= 0; 0 turns it off).
        glow_width (float): e-folding angle of the glow, degrees (> 0).
        horizon_blur (float): height of the ground–horizon blend in y, in (0, 1].
    """

    def __init__(self, sun_direction=(0.3, 0.57, -0.76), sun_radiance=(2.0e4, 1.9e4, 1.7e4),
                 sun_angular_radius: float = 2.0, sun_edge: float = 0.3,
                 zenith=(0.15, 0.3, 0.75), horizon=(0.7, 0.8, 0.95), ground=(0.12, 0.1, 0.08),
                 glow: float = 2e-4, glow_width: float = 10.0, horizon_blur: float = 0.02):
        owner = "Sky()"
        self.sun_direction = _direction(owner, "sun_direction", sun_direction)
        self.sun_radiance = _colour(owner, "sun_radiance", sun_radiance)
        self.sun_angular_radius = _number(owner, "sun_angular_radius", sun_angular_radius,
                                          0.0, 90.0, low_open=True)
        self.sun_edge = _number(owner, "sun_edge", sun_edge, 0.0, 1.0, low_open=True)
        self.zenith = _colour(owner, "zenith", zenith)
        self.horizon = _colour(owner, "horizon", horizon)
        self.ground = _colour(owner, "ground", ground)
        self.glow = _number(owner, "glow", glow, 0.0)
        self.glow_width = _number(owner, "glow_width", glow_width, 0.0, 180.0, low_open=True)
        self.horizon_blur = _number(owner, "horizon_blur", horizon_blur, 0.0, 1.0,
                                    low_open=True)

    def radiance(self, d) -> np.ndarray:
        """Radiance (float64 RGB ``[..., 3]``) arriving from directions ``d`` ``[..., 3]``."""
        d = _unit(d)
        y = d[..., 1:2]
        sky = self.horizon + (self.zenith - self.horizon) * np.sqrt(np.maximum(y, 0.0))
        ground_weight = _smoothstep(0.0, self.horizon_blur, -y)
        base = sky + (self.ground - sky) * ground_weight

        gamma = np.degrees(_angle_between(d, self.sun_direction))[..., None]
        radius, half_edge = self.sun_angular_radius, 0.5 * self.sun_edge * self.sun_angular_radius
        disk = 1.0 - _smoothstep(radius - half_edge, radius + half_edge, gamma)
        glow = self.glow * np.exp(-gamma / self.glow_width)
        return base + self.sun_radiance * (disk + glow)

    def dynamic_range(self, samples: int = 200_000, seed: int = 0) -> float:
        """max / min luminance over the sphere: the sun's centre against uniformly random
        directions (seeded), which find the darkest sky/ground value."""
        rng = np.random.default_rng(seed)
        directions = np.concatenate([rng.normal(size=(samples, 3)), self.sun_direction[None]])
        values = luminance(self.radiance(directions))
        return float(values.max() / values.min())


#: The seed's room colours (issue 3): +X red, −X green, +Y blue, −Y cyan, +Z yellow, −Z magenta.
AXIS_COLOURS = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 1, 1], [1, 1, 0], [1, 0, 1]],
                        dtype=np.float64)
AXIS_DIRECTIONS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
                           dtype=np.float64)


class OrientationEnvironment(_Environment):
    """An environment whose colour says which way a direction points, for orientation tests.

    Every octant has its own colour: channel k is ``high`` if the k-th coordinate is positive,
    else ``low`` (so R tells the sign of x, G of y, B of z, and any mirror flip or axis swap
    changes the colour). Around each of the six axes sits a round marker in the seed's room
    colour for that axis (+X red, −X green, +Y blue, −Y cyan, +Z yellow, −Z magenta) times
    ``marker``, brighter than any octant, with a smoothstep rim.

    Args:
        low, high (float): octant channel levels (0 <= low < high).
        marker (float): marker brightness (> high, so markers stand out).
        marker_radius (float): angular radius of the markers, degrees, in (0, 45).
        marker_edge (float): width of the marker rim, degrees (> 0).
    """

    def __init__(self, low: float = 0.1, high: float = 0.4, marker: float = 2.0,
                 marker_radius: float = 10.0, marker_edge: float = 2.0):
        owner = "OrientationEnvironment()"
        self.low = _number(owner, "low", low, 0.0)
        self.high = _number(owner, "high", high, self.low, low_open=True)
        self.marker = _number(owner, "marker", marker, self.high, low_open=True)
        self.marker_radius = _number(owner, "marker_radius", marker_radius, 0.0, 45.0,
                                     low_open=True)
        self.marker_edge = _number(owner, "marker_edge", marker_edge, 0.0, low_open=True)

    def radiance(self, d) -> np.ndarray:
        """Radiance (float64 RGB ``[..., 3]``) from directions ``d`` ``[..., 3]``."""
        d = _unit(d)
        colour = np.where(d > 0, self.high, self.low)
        # The nearest axis is the one with the largest d·axis; its angle decides the marker.
        cosines = d @ AXIS_DIRECTIONS.T
        nearest = np.argmax(cosines, axis=-1)
        angle = np.degrees(np.arccos(np.clip(np.take_along_axis(
            cosines, nearest[..., None], axis=-1), -1.0, 1.0)))
        half = 0.5 * self.marker_edge
        weight = 1.0 - _smoothstep(self.marker_radius - half, self.marker_radius + half, angle)
        return colour + (self.marker * AXIS_COLOURS[nearest] - colour) * weight


class CheckerEnvironment(_Environment):
    """A latitude–longitude checkerboard: ``squares`` squares per 180° of longitude and of
    latitude, alternating ``dark`` and ``bright`` (shows distortion and seams at a glance).

    Longitude φ = atan2(x, −z) (Mitsuba's u = φ / 2π), latitude θ = acos(y).
    """

    def __init__(self, squares: int = 8, dark: float = 0.05, bright: float = 1.0):
        owner = "CheckerEnvironment()"
        self.squares = _integer(owner, "squares", squares, 1)
        self.dark = _colour(owner, "dark", dark)
        self.bright = _colour(owner, "bright", bright)

    def radiance(self, d) -> np.ndarray:
        d = _unit(d)
        phi = np.arctan2(d[..., 0], -d[..., 2]) % (2 * np.pi)
        theta = np.arccos(np.clip(d[..., 1], -1.0, 1.0))
        cells = np.floor(phi / np.pi * self.squares) + np.floor(theta / np.pi * self.squares)
        odd = (cells.astype(np.int64) % 2 == 1)[..., None]
        return np.where(odd, self.bright, self.dark)


def _real_sh_basis(d: np.ndarray) -> np.ndarray:
    """Real spherical harmonics Y_lm for l <= 2 (9 functions, [..., 9]) of unit ``d``.

    The standard polynomial forms with their normalisation constants (Sloan, "Stupid
    Spherical Harmonics (SH) Tricks", GDC 2008, Appendix 2), written for +Y up: the l = 1
    band is (y, z, x) · 0.4886 and so on; only the span matters here.
    """
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    return np.stack([
        np.full_like(x, 0.282095),
        0.488603 * y, 0.488603 * z, 0.488603 * x,
        1.092548 * x * y, 1.092548 * y * z, 0.315392 * (3 * z * z - 1),
        1.092548 * x * z, 0.546274 * (x * x - y * y)], axis=-1)


#: max over the sphere of |Y_lm| for the basis above (for the positivity bound).
_SH_MAX = np.array([0.282095, 0.488603, 0.488603, 0.488603, 0.546274, 0.546274, 0.630784,
                    0.546274, 0.546274])


class SmoothEnvironment(_Environment):
    """A smooth, low-frequency environment: ``mean · (1 + contrast · f(d))`` where f is a
    seeded random combination of the real spherical harmonics of bands 1..``order`` (at most 2),
    scaled per channel so that |f| <= 1 everywhere. It is positive for contrast < 1 and has
    no features finer than ~90°, so map lookups and fits converge fast on it.

    Args:
        seed (int): seeds the coefficients.
        order (int): highest SH band, 1 or 2.
        mean (float | RGB): the average colour (the l = 0 term).
        contrast (float): relative amplitude of the variation, in [0, 1).
    """

    def __init__(self, seed: int = 0, order: int = 2, mean=(0.6, 0.5, 0.4),
                 contrast: float = 0.6):
        owner = "SmoothEnvironment()"
        self.seed = _integer(owner, "seed", seed)
        self.order = _integer(owner, "order", order, 1)
        if self.order > 2:
            raise ValueError(f"{owner}: order must be 1 or 2, got {order!r}")
        self.mean = _colour(owner, "mean", mean)
        self.contrast = _number(owner, "contrast", contrast, 0.0, 1.0)
        if self.contrast == 1.0:
            raise ValueError(f"{owner}: contrast must be < 1 (the radiance would touch 0)")
        count = (self.order + 1) ** 2
        coefficients = np.zeros((9, 3))
        coefficients[1:count] = np.random.default_rng(self.seed).normal(size=(count - 1, 3))
        bound = np.abs(coefficients).T @ _SH_MAX   # >= max |f| per channel
        self.coefficients = coefficients / bound   # [9, 3]: |f| <= 1 everywhere

    def radiance(self, d) -> np.ndarray:
        f = _real_sh_basis(_unit(d)) @ self.coefficients
        return self.mean * (1.0 + self.contrast * f)


#: Named analytic environments, for scene files and the CLI to refer to by name.
ENVIRONMENTS = {
    "sky": Sky,
    "orientation": OrientationEnvironment,
    "checker": CheckerEnvironment,
    "smooth": SmoothEnvironment,
}


def _call_registered(kind: str, registry: dict, name, kwargs: dict):
    """Look ``name`` up in ``registry`` and call it, with errors that list the valid choices."""
    if not isinstance(name, str) or name not in registry:
        raise ValueError(f"{kind}(): unknown {kind} {name!r}; valid names: "
                         f"{', '.join(sorted(registry))}")
    factory = registry[name]
    accepted = [p for p in inspect.signature(factory).parameters if p != "self"]
    unknown = sorted(set(kwargs) - set(accepted))
    if unknown:
        raise ValueError(f"{kind}(): {name!r} got unknown parameter(s) {unknown}; it accepts "
                         f"{accepted}")
    return factory(**kwargs)


def environment(name: str, **kwargs):
    """Make a named analytic environment (see :data:`ENVIRONMENTS`), e.g.
    ``environment("sky", sun_angular_radius=1.0)``.

    Returns:
        An object with ``radiance(d)`` that is also callable as ``env(d)`` (pass it to
        :func:`bake`).

    Raises:
        ValueError: unknown name (the message lists the valid names) or unknown parameter
            (the message lists the accepted ones), or a bad parameter value.
    """
    return _call_registered("environment", ENVIRONMENTS, name, kwargs)


# ------------------------------------------------------------------------------------------
#  Baking into maps
# ------------------------------------------------------------------------------------------

def bake(map_cls, shape, radiance_fn, supersample: int = 4, **map_kwargs):
    """Evaluate ``radiance_fn`` over a map's texels and return the map.

    Each texel is the average of ``radiance_fn`` at ``supersample``² directions: the
    map's own texel directions (``map_cls._texel_directions(shape, fx, fy)``, see
    :mod:`diffenv.maps.base`) at the stratified sub-texel offsets
    ``fx, fy ∈ {(i + ½) / supersample}``. Point-sampling at texel centres alone
    (``supersample=1``) would miss a sun smaller than a texel, or catch it at its peak in one
    texel: supersampling box-filters it, keeping its energy roughly right at any resolution.
    ``supersample=1`` returns exactly ``radiance_fn`` at the texel centres.

    Args:
        map_cls (type): LatLongMap, CubeMap, SphereMap, CylinderMap (any EnvironmentMap
            subclass implementing ``_texel_directions``).
        shape (tuple[int, ...]): the data shape, channels last (C = 3, or 1 for luminance),
            e.g. ``(256, 512, 3)`` or ``(6, 64, 64, 3)``.
        radiance_fn (callable): ``[N, 3]`` float64 directions (map frame) → ``[N, 3]`` RGB.
        supersample (int): sub-texel samples per axis (>= 1).
        **map_kwargs: passed to ``map_cls`` (``filter``, ``to_world``, ``to_eye``, ...). The
            directions are in the map's own frame: with a ``to_world`` rotation the baked map
            shows ``radiance_fn`` rotated by it.

    Returns:
        An instance of ``map_cls`` holding the float32 texels.

    Raises:
        ValueError: ``shape`` or ``supersample`` invalid, or ``radiance_fn`` returns the wrong
            shape or non-finite values.
    """
    owner = "bake()"
    if not callable(radiance_fn):
        raise TypeError(f"{owner}: radiance_fn must be callable, got {type(radiance_fn).__name__}")
    shape = tuple(shape)
    if not shape or not all(isinstance(n, (int, np.integer)) and n > 0 for n in shape) or \
            shape[-1] not in (1, 3):
        raise ValueError(f"{owner}: shape must be the map's data shape of positive integers with "
                         f"C = 1 or 3 channels last (e.g. (256, 512, 3)), got {shape!r}")
    n = _integer(owner, "supersample", supersample, 1)
    texel_shape = shape[:-1] + (3,)
    total = 0.0
    for i in range(n):
        for j in range(n):
            directions = np.array(map_cls._texel_directions(texel_shape, (i + 0.5) / n,
                                                            (j + 0.5) / n), dtype=np.float64).T
            values = np.asarray(radiance_fn(directions), dtype=np.float64)
            if values.shape != directions.shape:
                raise ValueError(f"{owner}: radiance_fn must map [N, 3] directions to [N, 3] RGB, "
                                 f"got {list(values.shape)} for {list(directions.shape)}")
            total = total + values
    texels = (total / (n * n)).reshape(texel_shape)
    if not np.all(np.isfinite(texels)):
        raise ValueError(f"{owner}: radiance_fn returned NaN or Inf values")
    if shape[-1] == 1:
        texels = luminance(texels)[..., None]
    return map_cls(texels.astype(np.float32), **map_kwargs)


# ------------------------------------------------------------------------------------------
#  Height patterns
# ------------------------------------------------------------------------------------------

def _resolution(owner: str, resolution) -> tuple[int, int]:
    """int N → (N, N); (H, W) → (H, W)."""
    if isinstance(resolution, (int, np.integer)) and not isinstance(resolution, bool):
        resolution = (resolution, resolution)
    if not (isinstance(resolution, (tuple, list)) and len(resolution) == 2 and all(
            isinstance(n, (int, np.integer)) and not isinstance(n, bool) and n >= 2
            for n in resolution)):
        raise ValueError(f"{owner}: resolution must be an integer N >= 2 or a pair (H, W) of "
                         f"integers >= 2, got {resolution!r}")
    return int(resolution[0]), int(resolution[1])


def _texel_uv(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Texel-centre coordinates: u [1, W] along columns, v [H, 1] along rows."""
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    return u[None, :], v[:, None]


def _splat(height: int, width: int, centres: np.ndarray, radius: float, amplitude: float
           ) -> np.ndarray:
    """Sum of compact bumps ``amplitude·(1 − r²/R²)³`` (C² at the rim) at uv ``centres``
    [K, 2], with periodic (minimum-image) distances in u and v.

    Each bump only touches texels within its radius, gathered as one fixed-size window per
    bump (vectorised over bumps). A window never holds a texel twice (``np.add.at`` would add
    it twice): one wider than the texture is replaced by one copy of every row/column.
    """
    result = np.zeros((height, width))
    if len(centres) == 0:
        return result

    def window(size: int) -> np.ndarray:
        # Texels more than ceil(R·size) + 1 away from the centre's texel lie beyond R.
        half = math.ceil(radius * size) + 1
        return np.arange(-half, half + 1) if 2 * half + 1 < size else np.arange(size)

    offsets_r, offsets_c = window(height), window(width)
    # Nearest texel to each centre, then the window around it: rows [K, R, 1], cols [K, 1, C].
    row0 = np.floor(centres[:, 1] * height).astype(np.int64)
    col0 = np.floor(centres[:, 0] * width).astype(np.int64)
    rows = (row0[:, None, None] + offsets_r[None, :, None]) % height
    cols = (col0[:, None, None] + offsets_c[None, None, :]) % width
    du = (cols + 0.5) / width - centres[:, 0, None, None]
    dv = (rows + 0.5) / height - centres[:, 1, None, None]
    du -= np.rint(du)   # minimum image: the texture repeats with period 1
    dv -= np.rint(dv)
    r2 = (du * du + dv * dv) / (radius * radius)
    values = amplitude * np.clip(1.0 - r2, 0.0, None) ** 3
    rows, cols = np.broadcast_arrays(rows, cols)
    np.add.at(result, (rows.ravel(), cols.ravel()), values.ravel())
    return result


def _random_bumps(owner: str, resolution, count, radius, amplitude: float, seed) -> np.ndarray:
    """``count`` compact bumps of ``amplitude`` at seeded uniform uv positions (checked args)."""
    height, width = _resolution(owner, resolution)
    count = _integer(owner, "count", count)
    radius = _number(owner, "radius", radius, 0.0, 0.5, low_open=True)
    seed = _integer(owner, "seed", seed)
    centres = np.random.default_rng(seed).random((count, 2))
    return _splat(height, width, centres, radius, amplitude).astype(np.float32)


def dimples(resolution=256, count: int = 300, radius: float = 0.025, depth: float = 1.0,
            seed: int = 0) -> np.ndarray:
    """Orange-skin dimples: ``count`` round pits at seeded uniform random uv positions.

    Each pit is ``−depth·(1 − r²/radius²)³`` (smooth, flat at its rim, deepest at its centre);
    overlapping pits add. Periodic in u and v (distances wrap around).

    Args:
        resolution (int | (int, int)): N (square) or (H, W), each >= 2.
        count (int): number of dimples (>= 0).
        radius (float): pit radius in uv units, in (0, 0.5].
        depth (float): pit depth in height units (>= 0); heights are in [−depth·k, 0], k the
            largest overlap count.
        seed (int): seeds the positions.

    Returns:
        numpy.ndarray: float32 [H, W].
    """
    depth = _number("dimples()", "depth", depth, 0.0)
    return _random_bumps("dimples()", resolution, count, radius, -depth, seed)


def bumps(resolution=256, count: int = 5, radius: float = 0.2, amplitude: float = 1.0,
          seed: int = 0) -> np.ndarray:
    """A few smooth round bumps, ``amplitude·(1 − r²/radius²)³`` each, at seeded uniform
    random uv positions; overlaps add. Periodic in u and v.

    Args:
        resolution (int | (int, int)): N (square) or (H, W), each >= 2.
        count (int): number of bumps (>= 0).
        radius (float): bump radius in uv units, in (0, 0.5].
        amplitude (float): peak height of one bump (any sign; negative makes pits).
        seed (int): seeds the positions.

    Returns:
        numpy.ndarray: float32 [H, W].
    """
    amplitude = _number("bumps()", "amplitude", amplitude)
    return _random_bumps("bumps()", resolution, count, radius, amplitude, seed)


def sine_waves(resolution=256, frequency_u: float = 4, frequency_v: float = 4,
               amplitude: float = 1.0) -> np.ndarray:
    """Two crossed sine wave trains: ``amplitude · ½ · (sin 2π f_u u + sin 2π f_v v)``.

    Its exact gradient is ``∂h/∂u = amplitude · π · f_u · cos 2π f_u u`` (and the same in v),
    which makes it the reference pattern for finite-difference bump normals. Integer
    frequencies make it periodic; 0 removes that wave train.

    Args:
        resolution (int | (int, int)): N (square) or (H, W), each >= 2.
        frequency_u, frequency_v (float): waves per unit u and v (>= 0).
        amplitude (float): peak-to-peak height of each wave train.

    Returns:
        numpy.ndarray: float32 [H, W], in [−amplitude, amplitude].
    """
    owner = "sine_waves()"
    height, width = _resolution(owner, resolution)
    frequency_u = _number(owner, "frequency_u", frequency_u, 0.0)
    frequency_v = _number(owner, "frequency_v", frequency_v, 0.0)
    amplitude = _number(owner, "amplitude", amplitude)
    u, v = _texel_uv(height, width)
    waves = np.sin(2 * np.pi * frequency_u * u) + np.sin(2 * np.pi * frequency_v * v)
    return (0.5 * amplitude * waves).astype(np.float32)


def bricks(resolution=256, rows: int = 8, columns: int = 4, mortar: float = 0.1,
           bevel: float = 0.1, depth: float = 1.0) -> np.ndarray:
    """A running-bond brick wall: bricks at height 0, mortar grooves ``depth`` lower, with
    smoothstep bevels between them; every other row is shifted by half a brick.

    Periodic in u; periodic in v for an even ``rows`` (the half-brick shift repeats every two
    rows). Texel centres point-sample the pattern: give a brick at least ~8 texels of height
    (``H >= 8·rows``) or thin mortar falls between samples.

    Args:
        resolution (int | (int, int)): N (square) or (H, W), each >= 2.
        rows, columns (int): bricks per unit v and u (>= 1).
        mortar (float): groove width as a fraction of a brick's height, in [0, 0.5).
        bevel (float): bevel width as a fraction of a brick's height, in (0, 0.5).
        depth (float): groove depth in height units.

    Returns:
        numpy.ndarray: float32 [H, W], in [−depth, 0].
    """
    owner = "bricks()"
    height, width = _resolution(owner, resolution)
    rows = _integer(owner, "rows", rows, 1)
    columns = _integer(owner, "columns", columns, 1)
    mortar = _number(owner, "mortar", mortar, 0.0, 0.5)
    if mortar >= 0.5:      # the docstring's [0, 0.5): at 0.5 the joints would fill every brick
        raise ValueError(f"{owner}: mortar must be in [0, 0.5), got {mortar!r}")
    bevel = _number(owner, "bevel", bevel, 0.0, 0.5, low_open=True)
    depth = _number(owner, "depth", depth)
    u, v = _texel_uv(height, width)
    y = v * rows                                     # in brick heights
    row_index = np.floor(y)
    x = u * columns + 0.5 * (row_index % 2)          # running bond: odd rows shifted
    # Distance to the nearest joint (joints at integer x and y) in uv units, expressed in
    # brick heights (1/rows of v): a brick is rows/columns brick heights wide.
    to_horizontal = np.abs(y - np.rint(y))
    to_vertical = np.abs(x - np.rint(x)) * (rows / columns)
    distance = np.minimum(to_horizontal, to_vertical)
    profile = _smoothstep(0.5 * mortar, 0.5 * mortar + bevel, distance)
    return (depth * (profile - 1.0)).astype(np.float32)


def step(resolution=64, position: float = 0.5, height: float = 1.0, axis: str = "u"
         ) -> np.ndarray:
    """A step discontinuity: 0 for u < ``position`` and ``height`` above (or along v), for
    stability tests of finite-difference bump normals. (As a repeating texture it also steps
    back down at u = 0/1.)

    Args:
        resolution (int | (int, int)): N (square) or (H, W), each >= 2.
        position (float): where the step is, in [0, 1] along ``axis``.
        height (float): the step's height.
        axis (str): ``"u"`` (the step runs down the columns) or ``"v"``.

    Returns:
        numpy.ndarray: float32 [H, W].
    """
    owner = "step()"
    rows, cols = _resolution(owner, resolution)
    position = _number(owner, "position", position, 0.0, 1.0)
    height = _number(owner, "height", height)
    if axis not in ("u", "v"):
        raise ValueError(f"{owner}: axis must be 'u' or 'v', got {axis!r}")
    u, v = _texel_uv(rows, cols)
    coordinate = np.broadcast_to(u if axis == "u" else v, (rows, cols))
    return np.where(coordinate >= position, height, 0.0).astype(np.float32)


#: Named height patterns (scene files: ``[objects.bump] pattern = "dimples"``).
HEIGHT_PATTERNS = {
    "dimples": dimples,
    "sine_waves": sine_waves,
    "bumps": bumps,
    "bricks": bricks,
    "step": step,
}


def height_pattern(name: str, **kwargs) -> np.ndarray:
    """Make a named height pattern (see :data:`HEIGHT_PATTERNS`), e.g.
    ``height_pattern("dimples", resolution=512, seed=3)``.

    Raises:
        ValueError: unknown name (the message lists the valid names), unknown parameter (the
            message lists the accepted ones), or a bad parameter value.
    """
    return _call_registered("height_pattern", HEIGHT_PATTERNS, name, kwargs)
