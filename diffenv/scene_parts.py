"""The parts of a scene: cameras, materials, lights, objects and the reference's settings.

Each part is a dataclass with a ``validate(owner, key)`` method: the one copy of its value
checks (ranges, degenerate cameras, zero directions), which both scene files and scenes built
in Python go through; errors are :class:`~diffenv.errors.SceneError` naming the key.

Conventions
-----------
* Camera: Mitsuba's ``perspective`` sensor (``src/sensors/perspective.cpp``):
  ``to_world = look_at(origin, target, up)``, ``fov`` is **horizontal** (``fov_axis = "x"``)
  in degrees, in (0, 180) like Mitsuba's own bound. :meth:`Camera.sensor_dict` builds exactly
  that sensor, so :func:`diffenv.render` and a Mitsuba reference see the same pixels.
* Object transform: ``rotate = [rx, ry, rz]`` degrees about x, then y, then z:
  ``to_world = T · Rz · Ry · Rx · S`` (Mitsuba's chained ``ScalarTransform4f`` calls
  right-multiply).
* Shapes are Mitsuba's own (``sphere``: unit sphere; ``cube``: [-1, 1]³; ``rectangle`` and
  ``disk``: z = 0, normal +z; ``cylinder``: radius 1, z in [0, 1], open; ``mesh``: ``.obj`` or
  ``.ply``), so their uv parametrisation is Mitsuba's (``docs/conventions.md``, section 6).
* ``rough_mirror``: a GGX conductor, ``alpha`` = Mitsuba's ``roughconductor`` ``alpha`` (the
  GGX α, not the "perceptual" √α), ``color`` = its constant Fresnel reflectance (Mitsuba's
  ``material = "none"`` with ``specular_reflectance = color``, not Schlick's F).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import mitsuba as mi
import numpy as np

from . import _checks
from ._checks import is_integer, is_real
from .errors import SceneError

__all__ = ["Camera", "Material", "Light", "SceneObject", "Reference", "MATERIALS",
           "MATERIAL_PARAMS", "SHAPES", "LIGHTS", "LIT_BY", "ALPHA_RANGE", "FOV_RANGE",
           "REFERENCE_ENVIRONMENTS", "REFERENCE_BUMPS", "INTERFACES", "ESTIMATORS",
           "check_environment_scale", "lit_by_environment", "lit_by_lights", "MESH_EXTENSIONS",
           "NEAR_CLIP", "FAR_CLIP"]

MATERIALS = ("mirror", "glass", "diffuse", "phong", "rough_mirror")
#: The :class:`Material` fields each kind uses (a scene file refuses the others).
MATERIAL_PARAMS = {"mirror": (), "glass": ("ior", "interfaces"), "diffuse": ("color", "lit_by"),
                   "phong": ("color", "specular", "exponent"),
                   "rough_mirror": ("alpha", "color")}
#: How environment lighting of rough mirrors and diffuse objects is computed
#: (``Scene.estimator``): unbiased Monte Carlo, or the prefiltered (split-sum / SH) preview.
ESTIMATORS = ("unbiased", "prefiltered")
#: How a diffuse object is lit (``Material.lit_by``).
LIT_BY = ("lights", "environment", "both")
#: ``Material.interfaces`` of glass: a solid dielectric object, or one refracting interface.
INTERFACES = ("solid", "single")
#: Range of ``rough_mirror`` α: above 0 (use ``mirror`` for α = 0) and at most 1 (GGX α > 1
#: is rougher than any real surface and beyond the prefiltered chain).
ALPHA_RANGE = (0.0, 1.0)
#: Open range of the horizontal field of view in degrees: Mitsuba's perspective sensor refuses
#: 180 (``tan(fov / 2)`` is infinite there) and 0 has no pixels.
FOV_RANGE = (0, 180)
SHAPES = ("sphere", "cube", "rectangle", "disk", "cylinder", "mesh")
#: Closed convex shapes (under any affine transform): a direction below the geometric tangent
#: plane enters the object.
CLOSED_CONVEX_SHAPES = ("sphere", "cube")
#: Shapes no ray leaving their surface can meet again: the closed convex ones and the planar
#: ones (an affine image of a convex or planar shape is convex or planar).
CONVEX_SHAPES = CLOSED_CONVEX_SHAPES + ("rectangle", "disk")
MESH_EXTENSIONS = {".obj": "obj", ".ply": "ply"}
LIGHTS = ("point", "directional")
#: ``Reference.environment``: an environment at infinity, or the walls of a finite room.
REFERENCE_ENVIRONMENTS = ("distant", "room")
#: ``Reference.bump``: Mitsuba's ``bumpmap`` BSDF, or a displaced mesh.
REFERENCE_BUMPS = ("bumpmap", "displaced")

#: Near and far clip of the perspective sensor (Mitsuba's defaults, written out so that the
#: renderer and the reference sensor cannot drift apart).
NEAR_CLIP = 1e-2
FAR_CLIP = 1e4

_TINY = 1e-12     # below this a vector counts as zero (camera degeneracies)


# ------------------------------------------------------------------------------------------
#  Value checks shared by every component (messages: "<owner>: <key> must be ..., got ...")
# ------------------------------------------------------------------------------------------

def _fail(owner: str, key: str, requirement: str, value) -> SceneError:
    return SceneError(f"{owner}: {key} {requirement}, got {value!r}")


def _checked(check, *args, **kwargs):
    """One of :mod:`diffenv._checks`' validators, its ValueError raised as a SceneError."""
    try:
        return check(*args, **kwargs)
    except ValueError as error:
        raise SceneError(str(error)) from None


def _vector(value) -> np.ndarray | None:
    """``value`` as 3 finite float64 numbers, or None if it is not that."""
    try:
        return _checks.vector("", "", value)
    except ValueError:
        return None


def _check_rgb(owner: str, key: str, value) -> None:
    rgb = _vector(value)
    if rgb is None or np.any(rgb < 0):
        raise _fail(owner, key, "must be 3 finite numbers >= 0", value)


# ------------------------------------------------------------------------------------------
#  The scene model
# ------------------------------------------------------------------------------------------

@dataclass
class Camera:
    """A pinhole camera, Mitsuba's ``perspective`` sensor (horizontal ``fov`` in degrees)."""

    origin: tuple = (0.0, 0.0, 4.0)
    target: tuple = (0.0, 0.0, 0.0)
    up: tuple = (0.0, 1.0, 0.0)
    fov: float = 40.0
    width: int = 256
    height: int = 256

    def validate(self, owner: str = "Camera.validate()", key: str = "camera") -> None:
        """Raise :class:`SceneError` naming ``key.<field>`` unless the camera can render.

        Sizes are integers >= 1, ``fov`` lies in :data:`FOV_RANGE` (open), the points are
        finite, ``target`` differs from ``origin`` and ``up`` is not along the view direction.
        """
        for name in ("width", "height"):
            _checked(_checks.count, owner, f"{key}.{name}", getattr(self, name))
        low, high = FOV_RANGE
        if not (is_real(self.fov) and low < self.fov < high):
            raise _fail(owner, f"{key}.fov", f"must be in ({low}, {high}) degrees", self.fov)
        for name in ("origin", "target", "up"):
            _checked(_checks.vector, owner, f"{key}.{name}", getattr(self, name))
        forward = _vector(self.target) - _vector(self.origin)
        if np.all(np.abs(forward) < _TINY):
            raise _fail(owner, f"{key}.target", f"must differ from {key}.origin", self.target)
        if np.all(np.abs(np.cross(forward, _vector(self.up))) < _TINY):
            raise _fail(owner, f"{key}.up", "must not be parallel to the view direction "
                                            "(target - origin)", self.up)

    def to_world(self) -> mi.ScalarTransform4f:
        """Camera-to-world transform: ``look_at(origin, target, up)`` (camera looks along +z)."""
        return mi.ScalarTransform4f().look_at(origin=list(map(float, self.origin)),
                                              target=list(map(float, self.target)),
                                              up=list(map(float, self.up)))

    def sensor_dict(self, spp: int = 1, sampler: str = "independent") -> dict:
        """The Mitsuba ``perspective`` sensor of this camera (box filter, RGB ``hdrfilm``).

        ``sampler`` is the Mitsuba sampler plugin: ``"independent"`` (references) or
        ``"multijitter"`` (stratified for any spp, like diffenv's own pixel samples: what an
        equal-spp comparison of the two renderers should use).
        """
        return {
            "type": "perspective",
            "fov": float(self.fov),
            "fov_axis": "x",
            "near_clip": NEAR_CLIP,
            "far_clip": FAR_CLIP,
            "to_world": self.to_world(),
            "sampler": {"type": sampler, "sample_count": int(spp)},
            "film": {"type": "hdrfilm", "width": int(self.width), "height": int(self.height),
                     "pixel_format": "rgb", "rfilter": {"type": "box"}},
        }


@dataclass
class Material:
    """Surface model; each ``kind`` reads only its :data:`MATERIAL_PARAMS` (colours linear RGB).

    ``lit_by`` (diffuse): ``"lights"`` (local model), ``"environment"`` (the environment's
    order-2 SH irradiance) or ``"both"`` (their sum). ``alpha`` (rough_mirror): GGX roughness in
    (0, 1], ``color`` its constant Fresnel reflectance. The default ``color`` (0.8) is the
    diffuse albedo; scene files give a rough_mirror (1, 1, 1) unless told otherwise.
    ``interfaces`` (glass): ``"solid"`` (a closed dielectric object, Mitsuba's ``dielectric``)
    or ``"single"`` (one refracting interface: a refraction map).
    """

    kind: str
    ior: float = 1.5
    color: tuple = (0.8, 0.8, 0.8)
    specular: tuple = (0.0, 0.0, 0.0)
    exponent: float = 32.0
    alpha: float = 0.1
    lit_by: str = "lights"
    interfaces: str = "solid"

    def validate(self, owner: str = "Material.validate()", key: str = "material") -> None:
        """Raise :class:`SceneError` naming ``key.<field>`` unless ``kind`` is known and the
        fields it uses (:data:`MATERIAL_PARAMS`) are in range; the others are not read."""
        _checked(_checks.choice, owner, f"{key}.kind", self.kind, MATERIALS)
        used = MATERIAL_PARAMS[self.kind]
        if "ior" in used:
            _checked(_checks.positive, owner, f"{key}.ior", self.ior)
        for name in ("color", "specular"):
            if name in used:
                _check_rgb(owner, f"{key}.{name}", getattr(self, name))
        if "exponent" in used:
            _checked(_checks.real, owner, f"{key}.exponent", self.exponent, minimum=0)
        low, high = ALPHA_RANGE
        if "alpha" in used and not (is_real(self.alpha) and low < self.alpha <= high):
            raise _fail(owner, f"{key}.alpha", f"must be a GGX alpha > {low} and <= {high}",
                        self.alpha)
        if "lit_by" in used:
            _checked(_checks.choice, owner, f"{key}.lit_by", self.lit_by, LIT_BY)
        if "interfaces" in used:
            _checked(_checks.choice, owner, f"{key}.interfaces", self.interfaces, INTERFACES)


def lit_by_environment(material: Material) -> bool:
    """Whether the environment lights a diffuse/phong ``material`` (only diffuse can be)."""
    return material.kind == "diffuse" and material.lit_by in ("environment", "both")


def lit_by_lights(material: Material) -> bool:
    """Whether the scene's lights light a diffuse/phong ``material`` (phong always is)."""
    return material.kind == "phong" or (material.kind == "diffuse"
                                        and material.lit_by in ("lights", "both"))


@dataclass
class Light:
    """A ``point`` light (``position``, radiant ``intensity`` in W/sr) or a ``directional``
    light (``direction`` it travels, like Mitsuba's, and ``irradiance``)."""

    kind: str
    position: tuple | None = None
    direction: tuple | None = None
    intensity: tuple = (1.0, 1.0, 1.0)
    irradiance: tuple = (1.0, 1.0, 1.0)

    def validate(self, owner: str = "Light.validate()", key: str = "light") -> None:
        """Raise :class:`SceneError` unless ``kind`` is known, a point light has a finite
        ``position``, a directional one a finite non-zero ``direction``, and its power
        (``intensity`` or ``irradiance``) is 3 finite numbers >= 0."""
        _checked(_checks.choice, owner, f"{key}.kind", self.kind, LIGHTS)
        point = self.kind == "point"
        needed, power = ("position", "intensity") if point else ("direction", "irradiance")
        vector = _vector(getattr(self, needed))
        if vector is None or (not point and not vector.any()):
            raise SceneError(f"{owner}: {key} ({self.kind}) needs a finite"
                             f"{'' if point else ' non-zero'} {needed}, "
                             f"got {getattr(self, needed)!r}")
        _check_rgb(owner, f"{key}.{power}", getattr(self, power))


@dataclass
class SceneObject:
    """One Mitsuba shape with a diffenv material and an optional bump map.

    ``bump`` (a :class:`~diffenv.shading.bump.HeightMap` / ``NormalMap`` or ``None``) is a plain
    attribute; rendering reads it at call time (:meth:`Scene.replace` swaps it without
    touching the original).
    """

    shape: str
    material: Material
    translate: tuple = (0.0, 0.0, 0.0)
    rotate: tuple = (0.0, 0.0, 0.0)
    scale: float | tuple = 1.0
    file: str | None = None
    bump: Any = None
    bump_spec: dict | None = None

    def validate(self, owner: str = "SceneObject.validate()", key: str = "object",
                 material_key: str | None = None) -> None:
        """Raise :class:`SceneError` unless the shape is known (a mesh with an ``.obj`` or
        ``.ply`` file), the transform is finite with a non-zero scale, and the material is
        valid (its fields are named under ``material_key``, default ``key.material``)."""
        self._check_shape(owner, key)
        for name in ("translate", "rotate"):
            _checked(_checks.vector, owner, f"{key}.{name}", getattr(self, name))
        scale = self.scale
        components = np.array([scale], float) if is_real(scale) else _vector(scale)
        if components is None or not components.all():
            raise _fail(owner, f"{key}.scale", "must be a non-zero number or 3 finite "
                                               "non-zero numbers", scale)
        self.material.validate(owner, material_key or f"{key}.material")

    def _check_shape(self, owner: str, key: str) -> None:
        _checked(_checks.choice, owner, f"{key}.shape", self.shape, SHAPES)
        if self.shape == "mesh":
            extension = (os.path.splitext(self.file)[1].lower() if isinstance(self.file, str)
                         else None)
            if extension not in MESH_EXTENSIONS:
                raise _fail(owner, f"{key}.file", "must be an .obj or .ply file", self.file)

    def to_world(self) -> mi.ScalarTransform4f:
        """``T · Rz · Ry · Rx · S`` (rotate: degrees about x, then y, then z)."""
        scale = self.scale
        from .maps.frames import euler_transform     # the environment's rotate shares it
        scale = [float(scale)] * 3 if is_real(scale) else list(map(float, scale))
        return (mi.ScalarTransform4f().translate(list(map(float, self.translate)))
                @ euler_transform(self.rotate) @ mi.ScalarTransform4f().scale(scale))

    def shape_dict(self) -> dict:
        """The Mitsuba shape dict (type, to_world, filename for meshes); no BSDF.

        Raises:
            SceneError: unknown shape, or a mesh without an ``.obj`` / ``.ply`` file.
        """
        self._check_shape("SceneObject.shape_dict()", "object")
        if self.shape == "mesh":
            return {"type": MESH_EXTENSIONS[os.path.splitext(self.file)[1].lower()],
                    "filename": self.file, "to_world": self.to_world()}
        return {"type": self.shape, "to_world": self.to_world()}

    def _geometry_key(self) -> tuple:
        return (self.shape, tuple(self.translate), tuple(self.rotate),
                self.scale if is_real(self.scale) else tuple(self.scale), self.file)


@dataclass
class Reference:
    """Settings of the path-traced reference (the optional ``[reference]`` table);
    ``max_depth = None`` is the scene's ``bounces + 1``; ``envmap_height = None`` shows a
    non-lat-long environment exactly (no resampling, ``diffenv.reference.map_emitter``)."""

    environment: str = "distant"
    room_size: float = 10.0
    bump: str = "bumpmap"
    max_depth: int | None = None
    envmap_height: int | None = None
    spp: int = 1024

    def validate(self, owner: str = "Reference.validate()", key: str = "reference") -> None:
        """Raise :class:`SceneError` unless the choices are known, ``room_size`` > 0, the
        counts are integers >= 1 and ``max_depth`` is too, or -1 (Mitsuba's "unlimited")."""
        _checked(_checks.choice, owner, f"{key}.environment", self.environment,
                 REFERENCE_ENVIRONMENTS)
        _checked(_checks.choice, owner, f"{key}.bump", self.bump, REFERENCE_BUMPS)
        _checked(_checks.positive, owner, f"{key}.room_size", self.room_size)
        if self.max_depth is not None and not (
                is_integer(self.max_depth) and (self.max_depth >= 1 or self.max_depth == -1)):
            raise _fail(owner, f"{key}.max_depth", "must be an integer >= 1 (or -1, unlimited)",
                        self.max_depth)
        for name in ("envmap_height", "spp"):
            if getattr(self, name) is not None:     # envmap_height None: chosen per map
                _checked(_checks.count, owner, f"{key}.{name}", getattr(self, name))


def check_environment_scale(owner: str, key: str, value) -> None:
    """Raise :class:`SceneError` unless the environment's radiance factor is finite, >= 0."""
    _checked(_checks.real, owner, key, value, minimum=0)
