"""The interface every environment map shares.

An environment map answers one question: the radiance arriving from world direction ``d``
(a distant environment, so the answer does not depend on where the query is made).

Subclass contract
-----------------
A subclass names its kind in the class statement (``class CubeMap(EnvironmentMap,
kind="cube")``, which registers it for the conversions of :mod:`~diffenv.maps.convert`), sets
``SHAPE_DOC`` (e.g. ``"[H, W, C]"``), validates the data shape in ``_check_shape(shape)``, and
implements

* ``_lookup_local(d, active) -> mi.Color3f``: ``d`` is a *unit*, finite direction in the map's
  own frame (the base class has already rotated and normalised it);
* ``_texel_directions(shape, fx, fy) -> mi.Vector3f`` (classmethod): the map-frame unit
  direction of every texel, flattened in storage order, at the sub-texel offset
  ``(fx, fy)`` in [0, 1) (½, ½ is the texel centre); ``fx`` runs along columns, ``fy`` along rows;
* ``texel_angle`` (property): the smallest angle between neighbouring texel centres (how fine a
  resampling must be to keep the map's detail).

The base class then provides ``lookup`` (any direction, robust to length, NaN and Inf), the
conversions ``to_cube``, ``to_latlong``, ``to_sphere`` and ``to_cylinder``, ``rotated`` and
``from_file``.

Frames
------
``to_world`` (see :mod:`~diffenv.maps.frames`) maps the map's own frame to world space, like the
``to_world`` of Mitsuba's ``envmap``. ``None`` (the default) means the identity.
"""

from __future__ import annotations

import copy

import drjit as dr
import mitsuba as mi
import numpy as np

from . import _sampling, convert
from .frames import apply_rotation, rotation_matrix


class EnvironmentMap:
    """Base class: a distant environment, stored as a float tensor of texels.

    Args:
        data (mi.TensorXf | numpy.ndarray): float32 texels, layout given by the subclass,
            C = 1 or 3 channels (linear radiance >= 0). A grad-enabled ``mi.TensorXf`` is used
            as is, so ``dr.backward`` through :meth:`lookup` reaches ``dr.grad(data)`` (a
            tensor is checked for finiteness only; host arrays for radiance >= 0 too). Image
            files go through :meth:`from_file`.
        filter (str): ``"linear"`` (bilinear, the default) or ``"nearest"``.
        to_world: rotation from the map's frame to world space (default identity).

    Raises:
        TypeError: non-float data, or a file path. ValueError: wrong shape, channel count,
            negative or non-finite data, unknown filter, or a to_world that is not a rotation.
    """

    SHAPE_DOC = "[...]"

    def __init_subclass__(cls, kind: str | None = None, **kwargs):
        """``class X(EnvironmentMap, kind="x")`` registers X for ``to_x`` conversions."""
        super().__init_subclass__(**kwargs)
        if kind is not None:
            convert.register(kind, cls)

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
        tensor = _sampling.as_tensor(f"{owner}.data", value, self.SHAPE_DOC, check_finite,
                                     nonnegative=True, from_file=f"{owner}.from_file(path)")
        shape = tuple(tensor.shape)
        self._check_shape(f"{owner}.data", shape)
        self.channels = _sampling.check_channels(f"{owner}.data", shape, self.SHAPE_DOC)
        self._data = tensor

    @classmethod
    def from_file(cls, path, **kwargs):
        """The map of an image file in this type's layout (keyword arguments: the
        constructor's, e.g. ``filter``, ``to_world``).

        The file is read by :func:`diffenv.io.read_image` (any of its formats; PNG/JPEG are
        sRGB-decoded to linear radiance); an RGBA image loads as its RGB, with a warning.

        Raises:
            FileNotFoundError: no such file. ImageError: not a readable image.
            ValueError: the image does not fit the map (the message names the file).
        """
        from .. import io     # lazy: image libraries are only needed when files are read
        image = io.read_image(path, alpha="drop")
        try:
            return cls(image, **kwargs)
        except ValueError as error:
            raise ValueError(f"{cls.__name__}.from_file(): '{path}': {error}") from None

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

    def rotated(self, rotation) -> "EnvironmentMap":
        """A copy turned in the world by ``rotation`` (its ``to_world`` becomes
        ``rotation · to_world``); the texels are shared, not copied.

        Args:
            rotation: a 3×3 rotation, 4×4 transform or ``mi.ScalarTransform4f`` (e.g.
                :func:`~diffenv.maps.frames.euler_transform` of a scene file's ``rotate``).
        """
        owner = f"{type(self).__name__}.rotated()"
        matrix = rotation_matrix(owner, "rotation", rotation)
        turned = copy.copy(self)
        if matrix is not None:
            turned._to_world = rotation_matrix(owner, "rotation", matrix @ self.to_world)
        return turned

    def _check_shape(self, owner: str, shape: tuple) -> None:
        raise NotImplementedError

    @property
    def texel_angle(self) -> float:
        """The smallest angle (radians) between the centres of neighbouring texels, where the
        map is finest: what a resampling must resolve to keep the map's detail."""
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
        :func:`~diffenv.maps._sampling.unit_direction`; non-finite and zero directions still
        return black.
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

    def texel_directions(self) -> np.ndarray:
        """The map-frame unit directions of the texel centres, on the host: float64,
        ``[*spatial, 3]`` (the data's shape with its channel axis replaced by xyz)."""
        shape = tuple(self.data.shape)
        d = type(self)._texel_directions(shape, 0.5, 0.5)
        return np.asarray(dr.ravel(d).numpy(), np.float64).reshape(shape[:-1] + (3,))

    # ---- conversions (box-filtered resampling, see diffenv.maps.convert) -------------

    def to_cube(self, resolution: int, filter: str | None = None):
        """Resample into a :class:`~diffenv.maps.cube.CubeMap` with faces of ``resolution``²."""
        return convert.to_cube(self, resolution, filter)

    def to_latlong(self, height: int, filter: str | None = None):
        """Resample into a :class:`~diffenv.maps.latlong.LatLongMap` of ``height × 2·height``."""
        return convert.to_latlong(self, height, filter)

    def to_cylinder(self, height: int, filter: str | None = None):
        """Resample into a :class:`~diffenv.maps.cylinder.CylinderMap` of ``height × 2·height``."""
        return convert.to_cylinder(self, height, filter)

    def to_sphere(self, resolution: int, to_eye=None, filter: str | None = None):
        """Resample into a :class:`~diffenv.maps.sphere.SphereMap` (``resolution``², eye frame
        ``to_eye``: the world→eye rotation, default identity)."""
        return convert.to_sphere(self, resolution, to_eye, filter)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(shape={list(self.shape)}, filter={self.filter!r})"



__all__ = ["EnvironmentMap"]
