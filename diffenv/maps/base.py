"""The interface every environment map shares, and resampling between map types.

An environment map answers one question: the radiance arriving from world direction ``d``
(a distant environment, so the answer does not depend on where the query is made).

Subclass contract
-----------------
A subclass sets ``SHAPE_DOC`` (e.g. ``"[H, W, C]"``), validates the data shape in
``_check_shape(shape)``, and implements

* ``_lookup_local(d, active) -> mi.Color3f``: ``d`` is a *unit*, finite direction in the map's
  own frame (the base class has already rotated and normalised it);
* ``_texel_directions(shape, fx, fy) -> mi.Vector3f`` (classmethod): the map-frame unit
  direction of every texel, flattened in storage order, at the sub-texel offset
  ``(fx, fy)`` in [0, 1) (½, ½ is the texel centre); ``fx`` runs along columns, ``fy`` along rows.

The base class then provides ``lookup`` (any direction, robust to length, NaN and Inf) and the
conversions ``to_cube``, ``to_latlong``, ``to_sphere`` and ``to_cylinder``.

Frames
------
``to_world`` (optional, a 3×3 rotation as nested lists, numpy array, ``mi.ScalarMatrix3f`` or
``mi.ScalarTransform4f``) maps the map's own frame to world space, like the ``to_world`` of
Mitsuba's ``envmap``. ``None`` (the default) means the identity and adds no operation to kernels.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from . import _sampling

#: Sub-texel offsets used when resampling one map into another (a 2×2 stratified box filter:
#: it halves the aliasing of point sampling when the target is coarser than the source).
RESAMPLE_OFFSETS = ((0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75))


def rotation_matrix(owner: str, name: str, rotation) -> np.ndarray | None:
    """A 3×3 float64 rotation from the accepted spellings, or None for the identity."""
    if rotation is None:
        return None
    if isinstance(rotation, (mi.ScalarTransform4f,)):
        rotation = np.array(rotation.matrix)[:3, :3]
    elif isinstance(rotation, mi.ScalarMatrix3f):
        rotation = np.array(rotation)
    try:
        matrix = np.asarray(rotation, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{owner}: {name} must be a 3x3 rotation, a 4x4 transform or an "
                        f"mi.ScalarTransform4f, got {type(rotation).__name__}") from None
    if matrix.shape == (4, 4):
        matrix = matrix[:3, :3]
    if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)):
        raise ValueError(f"{owner}: {name} must be a finite 3x3 rotation (or 4x4 transform), "
                         f"got shape {list(matrix.shape)}")
    if not np.allclose(matrix @ matrix.T, np.eye(3), atol=1e-5) or np.linalg.det(matrix) < 0:
        raise ValueError(f"{owner}: {name} must be a proper rotation (orthonormal, det +1), "
                         f"got {np.round(matrix, 4).tolist()} (det {np.linalg.det(matrix):.4g}); "
                         f"a rotate() axis must be a unit vector")
    if np.allclose(matrix, np.eye(3), atol=0, rtol=0):
        return None
    return matrix


def apply_rotation(matrix: np.ndarray | None, d: mi.Vector3f) -> mi.Vector3f:
    """``matrix @ d`` with the matrix baked in as literals (it is fixed per map)."""
    if matrix is None:
        return d
    # Python floats, not numpy scalars: ``np.float32 * mi.Float`` would let numpy convert the
    # Dr.Jit array (a host sync) and compute on the CPU.
    m = [[float(x) for x in row] for row in matrix.astype(np.float32)]
    return mi.Vector3f(m[0][0] * d.x + m[0][1] * d.y + m[0][2] * d.z,
                       m[1][0] * d.x + m[1][1] * d.y + m[1][2] * d.z,
                       m[2][0] * d.x + m[2][1] * d.y + m[2][2] * d.z)


class EnvironmentMap:
    """Base class: a distant environment, stored as a float tensor of texels.

    Args:
        data (mi.TensorXf | numpy.ndarray): float32 texels, layout given by the subclass,
            C = 1 or 3 channels (linear radiance). A grad-enabled ``mi.TensorXf`` is used as is,
            so ``dr.backward`` through :meth:`lookup` reaches ``dr.grad(data)``.
        filter (str): ``"linear"`` (bilinear, the default) or ``"nearest"``.
        to_world: rotation from the map's frame to world space (default identity).

    Raises:
        TypeError: non-float data. ValueError: wrong shape, channel count, non-finite data,
            unknown filter, or a to_world that is not a rotation.
    """

    SHAPE_DOC = "[...]"

    def __init__(self, data, filter: str = "linear", to_world=None):
        owner = f"{type(self).__name__}.__init__()"
        self.filter = _sampling.check_filter(owner, filter)
        self._to_world = rotation_matrix(owner, "to_world", to_world)
        self.data = data

    # ---- data -------------------------------------------------------------------------

    @property
    def data(self) -> mi.TensorXf:
        """The texel tensor. Assigning a new tensor re-validates its shape.

        Assigning a ``mi.TensorXf`` checks shape and dtype only (no host sync), so an
        optimisation loop can swap in the optimiser's tensor every iteration.
        """
        return self._data

    @data.setter
    def data(self, value):
        owner = f"{type(self).__name__}"
        check_finite = not isinstance(value, mi.TensorXf) or not (
            hasattr(self, "_data") or getattr(self, "_derived_data", False))
        tensor = _sampling.as_tensor(f"{owner}.data", value, self.SHAPE_DOC, check_finite)
        shape = tuple(tensor.shape)
        self._check_shape(f"{owner}.data", shape)
        self.channels = _sampling.check_channels(f"{owner}.data", shape, self.SHAPE_DOC)
        self._data = tensor

    @classmethod
    def _derived(cls, data: mi.TensorXf, **kwargs):
        """Wrap a tensor the library computed from already-validated maps (a conversion, a
        prefiltered level): the shape is checked, the finiteness is not — that check is a
        reduction and a host sync, which would otherwise run on every render of a fit."""
        instance = cls.__new__(cls)
        instance._derived_data = True
        instance.__init__(data, **kwargs)
        return instance

    @property
    def shape(self) -> tuple:
        return tuple(self._data.shape)

    @property
    def to_world(self) -> np.ndarray:
        """The map-to-world rotation as a 3×3 numpy array."""
        return np.eye(3) if self._to_world is None else self._to_world.copy()

    def _check_shape(self, owner: str, shape: tuple) -> None:
        raise NotImplementedError

    # ---- lookup -----------------------------------------------------------------------

    def lookup(self, d: mi.Vector3f, active: mi.Bool | bool = True, *,
               assume_unit: bool = False) -> mi.Color3f:
        """Radiance from world direction(s) ``d`` (any length; one lane per direction).

        Zero-length, NaN and infinite directions, and inactive lanes, return black (0) and
        propagate no gradient (and no NaN) to the texels or to ``d``.

        ``assume_unit=True`` is for callers whose directions are unit vectors by construction
        (camera rays, reflections and refractions of unit vectors, as in the renderer): it
        skips the overflow- and denormal-safe normalisation of
        :func:`~diffenv.maps._sampling.unit_direction` (about 90 of a lat-long lookup's 270 IR
        operations); non-finite and zero directions still return black.
        """
        if assume_unit:
            unit = mi.Vector3f(d)
            norm2 = dr.squared_norm(unit)
            valid = dr.isfinite(norm2) & (norm2 > 0)
            unit = dr.select(valid, unit, mi.Vector3f(0, 0, 1))
        else:
            unit, valid = _sampling.unit_direction(d)
        if self._to_world is not None:
            unit = apply_rotation(self._to_world.T, unit)     # world → map frame
        active = mi.Bool(active) & valid
        return dr.select(active, self._lookup_local(unit, active), 0)

    def _lookup_local(self, d: mi.Vector3f, active: mi.Bool) -> mi.Color3f:
        raise NotImplementedError

    @classmethod
    def _texel_directions(cls, shape: tuple, fx: float, fy: float) -> mi.Vector3f:
        raise NotImplementedError

    # ---- conversions ------------------------------------------------------------------

    def _resample(self, target_cls, shape: tuple, to_world: np.ndarray | None = None
                  ) -> mi.TensorXf:
        """Box-filtered resampling of this map onto ``target_cls``'s texel grid ``shape``.

        Each target texel averages the lookups in the directions of a 2×2 stratified set of
        points of its footprint. ``to_world`` is the target's map-to-world rotation.
        Differentiable with respect to this map's data.
        """
        total = mi.Color3f(0)
        for fx, fy in RESAMPLE_OFFSETS:
            local = target_cls._texel_directions(shape, fx, fy)
            total += self.lookup(apply_rotation(to_world, local))
        total *= 1.0 / len(RESAMPLE_OFFSETS)
        flat = dr.ravel(total)    # interleaved RGB: texel-major, channel-minor
        return mi.TensorXf(flat, shape=tuple(shape[:-1]) + (3,))

    def to_cube(self, resolution: int, filter: str | None = None):
        """Resample into a :class:`~diffenv.maps.cube.CubeMap` with faces of ``resolution``²."""
        from .cube import CubeMap
        n = _positive("to_cube()", "resolution", resolution)
        return CubeMap._derived(self._resample(CubeMap, (6, n, n, 3)),
                                filter=filter or self.filter)

    def to_latlong(self, height: int, filter: str | None = None):
        """Resample into a :class:`~diffenv.maps.latlong.LatLongMap` of ``height × 2·height``."""
        from .latlong import LatLongMap
        h = _positive("to_latlong()", "height", height, minimum=2)
        return LatLongMap._derived(self._resample(LatLongMap, (h, 2 * h, 3)),
                                   filter=filter or self.filter)

    def to_cylinder(self, height: int, filter: str | None = None):
        """Resample into a :class:`~diffenv.maps.cylinder.CylinderMap` of ``height × 2·height``."""
        from .cylinder import CylinderMap
        h = _positive("to_cylinder()", "height", height)
        return CylinderMap._derived(self._resample(CylinderMap, (h, 2 * h, 3)),
                           filter=filter or self.filter)

    def to_sphere(self, resolution: int, to_eye=None, filter: str | None = None):
        """Resample into a :class:`~diffenv.maps.sphere.SphereMap` (``resolution``², eye frame
        ``to_eye``: the world→eye rotation, default identity)."""
        from .sphere import SphereMap
        n = _positive("to_sphere()", "resolution", resolution)
        eye = rotation_matrix("to_sphere()", "to_eye", to_eye)
        to_world = None if eye is None else eye.T
        data = self._resample(SphereMap, (n, n, 3), to_world=to_world)
        return SphereMap._derived(data, to_eye=to_eye, filter=filter or self.filter)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(shape={list(self.shape)}, filter={self.filter!r})"


def _positive(owner: str, name: str, value, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{owner}: {name} must be an integer >= {minimum}, got {value!r}")
    return int(value)
