"""Scenes: the declarative ``scenes/*.toml`` files and the Python objects they become.

A :class:`Scene` holds cameras, objects (a Mitsuba shape, a diffenv material, an optional bump
map), an optional environment map and optional lights. :func:`load_scene` reads a TOML file with
:mod:`tomllib`; :func:`scene_from_dict` does the same from a parsed dict. Both reject unknown or
misspelt keys and wrong types with a :class:`~diffenv.errors.SceneError` that names the file, the
key, what was received and what is allowed. Relative paths resolve against the scene file's
folder (never the working directory).

Conventions
-----------
* Camera: Mitsuba's ``perspective`` sensor (mitsuba3@v3.9.1:src/sensors/perspective.cpp):
  ``to_world = look_at(origin, target, up)``, ``fov`` is **horizontal** (``fov_axis = "x"``,
  the default), in degrees. :meth:`Camera.sensor_dict` builds exactly that sensor, so
  :func:`diffenv.render` and a Mitsuba reference see the same pixels.
* Object transform: ``rotate = [rx, ry, rz]`` degrees about x, then y, then z, as the seed's
  vertex shader (``ModelViewMatrix * rz * ry * rx``): ``to_world = T · Rz · Ry · Rx · S``
  (Mitsuba's chained ``ScalarTransform4f().translate().rotate()...`` right-multiplies).
* Shapes are Mitsuba's own (``sphere``: unit sphere; ``cube``: [-1, 1]³; ``rectangle`` and
  ``disk``: z = 0, normal +z; ``cylinder``: radius 1, z in [0, 1], open; ``mesh``: ``.obj`` or
  ``.ply``), so their uv parametrisation is Mitsuba's (conventions.md §4.4).
* The environment is optional (``None`` is black, as is any direction it is not asked for).
  It lights mirrors, glass, rough mirrors and misses, and diffuse objects whose ``lit_by`` is
  ``"environment"`` or ``"both"``; lights light phong materials and diffuse objects whose
  ``lit_by`` is ``"lights"`` (the default, the behaviour before issue 7) or ``"both"``.
* ``rough_mirror`` (issue 7): a GGX conductor, ``alpha`` = Mitsuba's ``roughconductor``
  ``alpha`` (the GGX α, not the "perceptual" √α), ``color`` = its reflectance as a constant
  Fresnel term F = color (Mitsuba's ``material = "none"`` with ``specular_reflectance =
  color``; not Schlick's angle-dependent F). In scene files ``color`` defaults to
  (1, 1, 1) for ``rough_mirror`` (a white conductor, like ``mirror``).
"""

from __future__ import annotations

import math
import os

try:
    import tomllib
except ModuleNotFoundError:       # Python 3.10: the same parser, packaged as tomli
    import tomli as tomllib
from dataclasses import dataclass, field, fields
from typing import Any

import mitsuba as mi
import numpy as np

from .errors import SceneError

__all__ = ["Camera", "Material", "Light", "SceneObject", "Reference", "Scene",
           "load_scene", "scene_from_dict", "MATERIALS", "SHAPES", "LIGHTS", "ENVIRONMENTS",
           "LIT_BY", "ALPHA_RANGE", "lit_by_environment", "lit_by_lights"]

MATERIALS = ("mirror", "glass", "diffuse", "phong", "rough_mirror")
#: How a diffuse object is lit (``Material.lit_by``).
LIT_BY = ("lights", "environment", "both")
#: Range of ``rough_mirror`` α: above 0 (use ``mirror`` for α = 0) and at most 1 (GGX α > 1
#: is rougher than any real surface and beyond the prefiltered chain, see render.py).
ALPHA_RANGE = (0.0, 1.0)
SHAPES = ("sphere", "cube", "rectangle", "disk", "cylinder", "mesh")
LIGHTS = ("point", "directional")
ENVIRONMENTS = ("cube", "latlong", "sphere", "cylinder")
MESH_EXTENSIONS = {".obj": "obj", ".ply": "ply"}

#: Near and far clip of the perspective sensor (Mitsuba's defaults, written out so that the
#: renderer and the reference sensor cannot drift apart).
NEAR_CLIP = 1e-2
FAR_CLIP = 1e4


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
    """Surface model: ``mirror``, ``glass`` (``ior``), ``diffuse`` (``color``, ``lit_by``),
    ``phong`` (``color``, ``specular``, ``exponent``) or ``rough_mirror`` (``alpha``,
    ``color``); colours are linear RGB.

    ``lit_by`` (diffuse only): ``"lights"`` (the scene's lights, local model), ``"environment"``
    (the environment's order-2 SH irradiance) or ``"both"`` (their sum). ``alpha``
    (rough_mirror only): GGX roughness in (0, 1]; ``color`` is then the conductor's constant
    Fresnel reflectance (module docstring). Note the dataclass default ``color`` (0.8) is the
    diffuse albedo default; scene files give a rough_mirror (1, 1, 1) unless told otherwise.
    """

    kind: str
    ior: float = 1.5
    color: tuple = (0.8, 0.8, 0.8)
    specular: tuple = (0.0, 0.0, 0.0)
    exponent: float = 32.0
    alpha: float = 0.1
    lit_by: str = "lights"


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


@dataclass
class SceneObject:
    """One Mitsuba shape with a diffenv material and an optional bump map.

    ``bump`` (a :class:`~diffenv.shading.bump.HeightMap` / ``NormalMap`` or ``None``) is a plain
    attribute: replace it (or its data) between renders; rendering reads it at call time.
    """

    shape: str
    material: Material
    translate: tuple = (0.0, 0.0, 0.0)
    rotate: tuple = (0.0, 0.0, 0.0)
    scale: float | tuple = 1.0
    file: str | None = None
    bump: Any = None
    bump_spec: dict | None = None

    def to_world(self) -> mi.ScalarTransform4f:
        """``T · Rz · Ry · Rx · S`` (rotate: degrees about x, then y, then z)."""
        scale = self.scale
        scale = [float(scale)] * 3 if isinstance(scale, (int, float)) else list(map(float, scale))
        rx, ry, rz = map(float, self.rotate)
        return (mi.ScalarTransform4f().translate(list(map(float, self.translate)))
                .rotate([0, 0, 1], rz).rotate([0, 1, 0], ry).rotate([1, 0, 0], rx)
                .scale(scale))

    def shape_dict(self) -> dict:
        """The Mitsuba shape dict (type, to_world, filename for meshes); no BSDF."""
        if self.shape == "mesh":
            if self.file is None:
                raise SceneError("SceneObject.shape_dict(): a mesh needs a file (.obj or .ply)")
            extension = os.path.splitext(self.file)[1].lower()
            if extension not in MESH_EXTENSIONS:
                raise SceneError(f"SceneObject.shape_dict(): mesh file {self.file!r} has "
                                 f"extension {extension!r}; allowed: .obj, .ply")
            return {"type": MESH_EXTENSIONS[extension], "filename": self.file,
                    "to_world": self.to_world()}
        if self.shape not in SHAPES:
            raise SceneError(f"SceneObject.shape_dict(): shape {self.shape!r} is not one of "
                             f"{', '.join(SHAPES)}")
        return {"type": self.shape, "to_world": self.to_world()}

    def _geometry_key(self) -> tuple:
        return (self.shape, tuple(self.translate), tuple(self.rotate),
                self.scale if isinstance(self.scale, (int, float)) else tuple(self.scale),
                self.file)


@dataclass
class Reference:
    """Settings of the path-traced reference (the optional ``[reference]`` table)."""

    environment: str = "distant"
    room_size: float = 10.0
    bump: str = "bumpmap"
    max_depth: int = 16
    envmap_height: int = 512
    spp: int = 1024


@dataclass
class Scene:
    """Cameras, objects, an optional environment map and optional lights.

    ``environment`` (a :class:`~diffenv.maps.base.EnvironmentMap` or ``None`` = black) and each
    object's ``bump`` are plain attributes; :func:`diffenv.render` reads them at call time.
    """

    cameras: list
    objects: list
    environment: Any = None
    environment_scale: float = 1.0
    lights: list = field(default_factory=list)
    reference: Reference = field(default_factory=Reference)
    path: str | None = None
    source: str | None = None

    def __post_init__(self):
        self._mitsuba_cache: tuple | None = None

    def camera(self, index: int) -> Camera:
        """Camera ``index``; ValueError naming the valid range otherwise."""
        if isinstance(index, bool) or not isinstance(index, int) \
                or not 0 <= index < len(self.cameras):
            raise ValueError(f"Scene.camera(): camera index must be an integer in "
                             f"[0, {len(self.cameras) - 1}] (the scene has {len(self.cameras)} "
                             f"camera(s)), got {index!r}")
        return self.cameras[index]

    def mitsuba_scene(self) -> mi.Scene:
        """The Mitsuba scene of the objects' shapes only (ids ``object_<i>``), for ray casting.

        Cached; rebuilt when an object's shape, transform or file changes, or when the Mitsuba
        variant changed (arrays of another backend cannot be used).
        """
        key = (mi.variant(), tuple(obj._geometry_key() for obj in self.objects))
        if self._mitsuba_cache is None or self._mitsuba_cache[0] != key:
            description = {"type": "scene"}
            for index, obj in enumerate(self.objects):
                description[f"object_{index}"] = obj.shape_dict()
            self._mitsuba_cache = (key, mi.load_dict(description))
        return self._mitsuba_cache[1]


# ------------------------------------------------------------------------------------------
#  Parsing helpers (each names the key, what was received and what is allowed)
# ------------------------------------------------------------------------------------------

class _Context:
    """Where a value came from: the file and the dotted key path, for error messages."""

    def __init__(self, source: str, base_dir: str | None):
        self.source = source
        self.base_dir = base_dir

    def error(self, key: str, message: str) -> SceneError:
        return SceneError(f"{self.source}: {key}: {message}")

    def table(self, key: str, value, allowed: tuple) -> dict:
        if not isinstance(value, dict):
            raise self.error(key, f"expected a table, got {_describe(value)}")
        for name in value:
            if name not in allowed:
                raise self.error(f"{key}.{name}" if key else name,
                                 f"unknown key {name!r}; allowed keys: {', '.join(allowed)}")
        return value

    def number(self, key: str, value, minimum=None, exclusive=False, maximum=None) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            raise self.error(key, f"expected a finite number, got {_describe(value)}")
        low_fail = minimum is not None and (value <= minimum if exclusive else value < minimum)
        if low_fail or (maximum is not None and value > maximum):
            parts = [] if minimum is None else [f"> {minimum}" if exclusive else f">= {minimum}"]
            if maximum is not None:
                parts.append(f"<= {maximum}")
            bound = " and ".join(parts)
            raise self.error(key, f"expected a number {bound}, got {value!r}")
        return float(value)

    def integer(self, key: str, value, minimum: int = 1) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            raise self.error(key, f"expected an integer >= {minimum}, got {_describe(value)}")
        return int(value)

    def vector(self, key: str, value, length: int = 3, minimum=None) -> tuple:
        if not isinstance(value, (list, tuple)) or len(value) != length:
            raise self.error(key, f"expected a list of {length} numbers, got {_describe(value)}")
        return tuple(self.number(f"{key}[{i}]", v, minimum) for i, v in enumerate(value))

    def choice(self, key: str, value, allowed: tuple) -> str:
        if not isinstance(value, str) or value not in allowed:
            raise self.error(key, f"got {_describe(value)}; allowed: {', '.join(allowed)}")
        return value

    def string(self, key: str, value) -> str:
        if not isinstance(value, str) or not value:
            raise self.error(key, f"expected a non-empty string, got {_describe(value)}")
        return value

    def path(self, key: str, value) -> str:
        """A file path resolved against the scene file's folder; it must exist."""
        name = self.string(key, value)
        if not os.path.isabs(name) and self.base_dir is None:
            # never the working directory (a scene dict has no folder of its own)
            raise self.error(key, f"relative path {name!r} needs base_dir (scene_from_dict) or "
                                  f"a scene file (load_scene); or give an absolute path")
        resolved = os.path.abspath(name if os.path.isabs(name) else
                                   os.path.join(self.base_dir, name))
        if not os.path.isfile(resolved):
            raise self.error(key, f"file {name!r} not found (looked for {resolved})")
        return resolved

    def required(self, key: str, table: dict, name: str):
        if name not in table:
            raise self.error(key, f"missing required key {name!r}")
        return table[name]


def _describe(value) -> str:
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{text} ({type(value).__name__})"


# ------------------------------------------------------------------------------------------
#  Tables
# ------------------------------------------------------------------------------------------

TOP_KEYS = ("description", "camera", "cameras", "environment", "objects", "lights", "reference")
CAMERA_KEYS = tuple(f.name for f in fields(Camera))
ENVIRONMENT_KEYS = ("type", "file", "pattern", "params", "resolution", "scale", "filter",
                    "faces", "cross", "colors", "to_eye")
OBJECT_KEYS = ("shape", "material", "translate", "rotate", "scale", "file", "ior", "color",
               "specular", "exponent", "alpha", "lit_by", "bump")
BUMP_KEYS = ("kind", "file", "pattern", "params", "resolution", "scale", "filter")
LIGHT_KEYS = ("type", "position", "direction", "intensity", "irradiance")
REFERENCE_KEYS = tuple(f.name for f in fields(Reference))
#: Material parameters each kind accepts (others in its object table are an error).
MATERIAL_PARAMS = {"mirror": (), "glass": ("ior",), "diffuse": ("color", "lit_by"),
                   "phong": ("color", "specular", "exponent"),
                   "rough_mirror": ("alpha", "color")}
DEFAULT_RESOLUTION = 256


def _camera(ctx: _Context, key: str, table) -> Camera:
    table = ctx.table(key, table, CAMERA_KEYS)
    camera = Camera()
    for name in ("origin", "target", "up"):
        if name in table:
            setattr(camera, name, ctx.vector(f"{key}.{name}", table[name]))
    if "fov" in table:
        camera.fov = ctx.number(f"{key}.fov", table["fov"], 0, exclusive=True, maximum=179)
    for name in ("width", "height"):
        if name in table:
            setattr(camera, name, ctx.integer(f"{key}.{name}", table[name]))
    forward = [t - o for t, o in zip(camera.target, camera.origin)]
    if all(abs(f) < 1e-12 for f in forward):
        raise ctx.error(key, f"origin and target are the same point {camera.origin}")
    cross = (forward[1] * camera.up[2] - forward[2] * camera.up[1],
             forward[2] * camera.up[0] - forward[0] * camera.up[2],
             forward[0] * camera.up[1] - forward[1] * camera.up[0])
    if all(abs(c) < 1e-12 for c in cross):
        raise ctx.error(f"{key}.up", f"up {camera.up} is parallel to the view direction")
    return camera


def _material(ctx: _Context, key: str, table: dict) -> Material:
    kind = ctx.choice(f"{key}.material", ctx.required(key, table, "material"), MATERIALS)
    for name in ("ior", "color", "specular", "exponent", "alpha", "lit_by"):
        if name in table and name not in MATERIAL_PARAMS[kind]:
            allowed = ", ".join(MATERIAL_PARAMS[kind]) or "none"
            raise ctx.error(f"{key}.{name}", f"not a parameter of material {kind!r} "
                                             f"(its parameters: {allowed})")
    material = Material(kind)
    if kind == "rough_mirror":
        material.color = (1.0, 1.0, 1.0)     # a white conductor unless a colour is given
    if "alpha" in table:
        material.alpha = ctx.number(f"{key}.alpha", table["alpha"], ALPHA_RANGE[0],
                                    exclusive=True, maximum=ALPHA_RANGE[1])
    if "lit_by" in table:
        material.lit_by = ctx.choice(f"{key}.lit_by", table["lit_by"], LIT_BY)
    if "ior" in table:
        material.ior = ctx.number(f"{key}.ior", table["ior"], 0, exclusive=True)
    for name in ("color", "specular"):
        if name in table:
            setattr(material, name, ctx.vector(f"{key}.{name}", table[name], minimum=0))
    if "exponent" in table:
        material.exponent = ctx.number(f"{key}.exponent", table["exponent"], 0)
    return material


def _texture_source(ctx: _Context, key: str, table: dict) -> tuple[str | None, str | None]:
    """(file, pattern): exactly one of them for a bump map."""
    has_file, has_pattern = "file" in table, "pattern" in table
    if has_file == has_pattern:
        raise ctx.error(key, "give exactly one of 'file' or 'pattern'")
    if has_file:
        return ctx.path(f"{key}.file", table["file"]), None
    return None, ctx.string(f"{key}.pattern", table["pattern"])


def _pattern_only(ctx: _Context, key: str, table: dict, is_pattern: bool) -> None:
    """'resolution' and 'params' only mean something for a procedural pattern: refuse them
    with any other source rather than accept and ignore them."""
    for name in ("resolution", "params"):
        if name in table and not is_pattern:
            raise ctx.error(f"{key}.{name}", "only a 'pattern' source takes 'resolution' and "
                                             "'params'")


def _params(ctx: _Context, key: str, table: dict) -> dict:
    params = table.get("params", {})
    if not isinstance(params, dict):
        raise ctx.error(f"{key}.params", f"expected a table of pattern arguments, "
                                         f"got {_describe(params)}")
    return dict(params)


def _bump(ctx: _Context, key: str, table) -> tuple[Any, dict]:
    from .shading.bump import HeightMap, NormalMap
    from . import io, procedural

    table = ctx.table(key, table, BUMP_KEYS)
    kind = ctx.choice(f"{key}.kind", table.get("kind", "height"), ("height", "normal"))
    file, pattern = _texture_source(ctx, key, table)
    _pattern_only(ctx, key, table, pattern is not None)
    spec = {"kind": kind, "file": file, "pattern": pattern, "params": _params(ctx, key, table)}
    if "resolution" in table:
        spec["resolution"] = ctx.integer(f"{key}.resolution", table["resolution"], 2)
    if kind == "normal" and ("scale" in table or pattern is not None):
        raise ctx.error(key, "a normal map takes only 'file' (and 'filter'); 'scale' and "
                             "'pattern' are for height maps")
    scale = ctx.number(f"{key}.scale", table.get("scale", 1.0))
    spec["scale"] = scale
    filter_kw = {}
    if "filter" in table:
        filter_kw["filter"] = ctx.choice(f"{key}.filter", table["filter"], ("linear", "nearest"))
        spec["filter"] = filter_kw["filter"]
    try:
        if file is not None:
            data = io.read_image(file, linear=False)   # heights / normals are raw values
            if kind == "normal":
                return NormalMap(data, **filter_kw), spec
            return HeightMap(data[..., 0] if data.ndim == 3 else data, scale=scale,
                             **filter_kw), spec
        resolution = spec.get("resolution", DEFAULT_RESOLUTION)
        heights = procedural.height_pattern(pattern, resolution=resolution, **spec["params"])
        return HeightMap(heights, scale=scale, **filter_kw), spec
    except SceneError:
        raise
    except (ValueError, TypeError, KeyError) as error:
        raise ctx.error(key, str(error)) from None


def _object(ctx: _Context, key: str, table) -> SceneObject:
    table = ctx.table(key, table, OBJECT_KEYS)
    shape = ctx.choice(f"{key}.shape", ctx.required(key, table, "shape"), SHAPES)
    obj = SceneObject(shape, _material(ctx, key, table))
    for name in ("translate", "rotate"):
        if name in table:
            setattr(obj, name, ctx.vector(f"{key}.{name}", table[name]))
    if "scale" in table:
        value = table["scale"]
        obj.scale = (ctx.vector(f"{key}.scale", value) if isinstance(value, (list, tuple))
                     else ctx.number(f"{key}.scale", value))
        components = obj.scale if isinstance(obj.scale, tuple) else (obj.scale,)
        if any(c == 0 for c in components):
            raise ctx.error(f"{key}.scale", f"must be non-zero, got {value!r}")
    if shape == "mesh":
        obj.file = ctx.path(f"{key}.file", ctx.required(key, table, "file"))
        extension = os.path.splitext(obj.file)[1].lower()
        if extension not in MESH_EXTENSIONS:
            raise ctx.error(f"{key}.file", f"got extension {extension!r}; allowed: .obj, .ply")
    elif "file" in table:
        raise ctx.error(f"{key}.file", f"only shape = 'mesh' takes a file (shape is {shape!r})")
    if "bump" in table:
        obj.bump, obj.bump_spec = _bump(ctx, f"{key}.bump", table["bump"])
    return obj


def _light(ctx: _Context, key: str, table) -> Light:
    table = ctx.table(key, table, LIGHT_KEYS)
    kind = ctx.choice(f"{key}.type", ctx.required(key, table, "type"), LIGHTS)
    needs, forbidden = (("position", ("direction", "irradiance")) if kind == "point"
                        else ("direction", ("position", "intensity")))
    for name in forbidden:
        if name in table:
            raise ctx.error(f"{key}.{name}", f"not a parameter of a {kind!r} light")
    light = Light(kind)
    vector = ctx.vector(f"{key}.{needs}", ctx.required(key, table, needs))
    if needs == "direction" and all(v == 0 for v in vector):
        raise ctx.error(f"{key}.direction", "must be a non-zero vector")
    setattr(light, needs, vector)
    power = "intensity" if kind == "point" else "irradiance"
    if power in table:
        setattr(light, power, ctx.vector(f"{key}.{power}", table[power], minimum=0))
    return light


def _environment(ctx: _Context, key: str, table) -> tuple[Any, float]:
    from . import io, procedural
    from .maps import CubeMap, CylinderMap, LatLongMap, SphereMap

    table = ctx.table(key, table, ENVIRONMENT_KEYS)
    kind = ctx.choice(f"{key}.type", ctx.required(key, table, "type"), ENVIRONMENTS)
    scale = ctx.number(f"{key}.scale", table.get("scale", 1.0), 0)
    sources = [name for name in ("file", "pattern", "faces", "cross", "colors") if name in table]
    allowed_sources = ("file", "pattern", "faces", "cross", "colors") if kind == "cube" \
        else ("file", "pattern")
    for name in sources:
        if name not in allowed_sources:
            raise ctx.error(f"{key}.{name}", f"not a source of a {kind!r} map; allowed: "
                                             f"{', '.join(allowed_sources)}")
    if len(sources) != 1:
        raise ctx.error(key, f"give exactly one of {', '.join(allowed_sources)}; got "
                             f"{', '.join(sources) or 'none'}")
    _pattern_only(ctx, key, table, sources[0] == "pattern")
    if "to_eye" in table and kind != "sphere":
        raise ctx.error(f"{key}.to_eye", f"only a 'sphere' map has to_eye (type is {kind!r})")
    kwargs = {}
    if "filter" in table:
        kwargs["filter"] = ctx.choice(f"{key}.filter", table["filter"], ("linear", "nearest"))
    if "to_eye" in table:
        rows = table["to_eye"]
        if not isinstance(rows, list) or len(rows) != 3:
            raise ctx.error(f"{key}.to_eye", f"expected a 3x3 matrix (3 lists of 3 numbers), "
                                             f"got {_describe(rows)}")
        kwargs["to_eye"] = [list(ctx.vector(f"{key}.to_eye[{i}]", r)) for i, r in
                            enumerate(rows)]
    resolution = ctx.integer(f"{key}.resolution", table.get("resolution", DEFAULT_RESOLUTION), 1)
    map_cls = {"cube": CubeMap, "latlong": LatLongMap, "sphere": SphereMap,
               "cylinder": CylinderMap}[kind]
    source = sources[0]
    try:
        if source == "colors":
            colors = table["colors"]
            if not isinstance(colors, list) or len(colors) != 6:
                raise ctx.error(f"{key}.colors", f"expected 6 RGB colours (+X, -X, +Y, -Y, +Z, "
                                                 f"-Z), got {_describe(colors)}")
            rgb = [list(ctx.vector(f"{key}.colors[{i}]", c, minimum=0))
                   for i, c in enumerate(colors)]
            return CubeMap.from_colors(rgb, **kwargs), scale
        if source == "faces":
            faces = table["faces"]
            if not isinstance(faces, list) or len(faces) != 6:
                raise ctx.error(f"{key}.faces", f"expected 6 files (+X, -X, +Y, -Y, +Z, -Z), "
                                                f"got {_describe(faces)}")
            paths = [ctx.path(f"{key}.faces[{i}]", f) for i, f in enumerate(faces)]
            return CubeMap.from_face_files(paths, **kwargs), scale
        if source == "cross":
            return CubeMap.from_cross_file(ctx.path(f"{key}.cross", table["cross"]),
                                           **kwargs), scale
        if source == "file":
            image = io.read_image(ctx.path(f"{key}.file", table["file"]))
            return map_cls(image, **kwargs), scale
        pattern = ctx.string(f"{key}.pattern", table["pattern"])
        radiance = procedural.environment(pattern, **_params(ctx, key, table))
        shape = {"cube": (6, resolution, resolution, 3), "sphere": (resolution, resolution, 3),
                 "latlong": (resolution, 2 * resolution, 3),
                 "cylinder": (resolution, 2 * resolution, 3)}[kind]
        if "to_eye" in kwargs:
            # bake() evaluates at map-frame (eye-frame) directions; a procedural sky is defined
            # in the world, so rotate back: world = to_eyeᵀ · eye, i.e. row vectors d @ to_eye.
            to_eye = np.asarray(kwargs["to_eye"], dtype=np.float64)
            world_radiance = radiance
            radiance = lambda d: world_radiance(np.asarray(d) @ to_eye)  # noqa: E731
        return procedural.bake(map_cls, shape, radiance, **kwargs), scale
    except SceneError:
        raise
    except (ValueError, TypeError, KeyError, OSError) as error:
        raise ctx.error(key, str(error)) from None


# ------------------------------------------------------------------------------------------
#  Entry points
# ------------------------------------------------------------------------------------------

def scene_from_dict(description: dict, base_dir: str | None = None,
                    source: str = "<scene dict>") -> Scene:
    """Build a :class:`Scene` from a parsed-TOML-like dict.

    Args:
        description (dict): the tables of a scene file (see the module docstring).
        base_dir (str | None): folder that relative paths resolve against (the scene file's).
        source (str): name used in error messages.

    Raises:
        SceneError: unknown or misspelt key, wrong type or value, missing file.
    """
    ctx = _Context(source, base_dir)
    ctx.table("", description, TOP_KEYS)
    if "description" in description:
        ctx.string("description", description["description"])
    if "camera" in description and "cameras" in description:
        raise ctx.error("camera", "give either [camera] or [[cameras]], not both")
    if "cameras" in description:
        views = description["cameras"]
        if not isinstance(views, list) or not views:
            raise ctx.error("cameras", f"expected a non-empty array of tables, "
                                       f"got {_describe(views)}")
        cameras = [_camera(ctx, f"cameras[{i}]", v) for i, v in enumerate(views)]
    else:
        cameras = [_camera(ctx, "camera", description.get("camera", {}))]

    objects = description.get("objects", [])
    if not isinstance(objects, list):
        raise ctx.error("objects", f"expected an array of tables ([[objects]]), "
                                   f"got {_describe(objects)}")
    objects = [_object(ctx, f"objects[{i}]", o) for i, o in enumerate(objects)]

    lights = description.get("lights", [])
    if not isinstance(lights, list):
        raise ctx.error("lights", f"expected an array of tables ([[lights]]), "
                                  f"got {_describe(lights)}")
    lights = [_light(ctx, f"lights[{i}]", light) for i, light in enumerate(lights)]

    environment, environment_scale = None, 1.0
    if "environment" in description:
        environment, environment_scale = _environment(ctx, "environment",
                                                      description["environment"])

    reference = Reference()
    if "reference" in description:
        table = ctx.table("reference", description["reference"], REFERENCE_KEYS)
        if "environment" in table:
            reference.environment = ctx.choice("reference.environment", table["environment"],
                                               ("distant", "room"))
        if "bump" in table:
            reference.bump = ctx.choice("reference.bump", table["bump"],
                                        ("bumpmap", "displaced"))
        if "room_size" in table:
            reference.room_size = ctx.number("reference.room_size", table["room_size"], 0,
                                             exclusive=True)
        if "max_depth" in table:
            reference.max_depth = ctx.integer("reference.max_depth", table["max_depth"], 1)
        for name in ("envmap_height", "spp"):
            if name in table:
                setattr(reference, name, ctx.integer(f"reference.{name}", table[name], 1))

    return Scene(cameras=cameras, objects=objects, environment=environment,
                 environment_scale=environment_scale, lights=lights, reference=reference)


def load_scene(path) -> Scene:
    """Read a scene file (TOML); relative paths in it resolve against its folder.

    Raises:
        FileNotFoundError: no such file.
        SceneError: malformed TOML, unknown key, wrong type or value (the message names the
            file and the key).
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"load_scene(): scene file {path!r} not found")
    with open(path, "rb") as handle:
        raw = handle.read()
    try:
        text = raw.decode("utf-8")
        description = tomllib.loads(text)
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as error:
        raise SceneError(f"{path}: not a valid TOML file: {error}") from None
    scene = scene_from_dict(description, base_dir=os.path.dirname(os.path.abspath(path)),
                            source=path)
    scene.path = os.path.abspath(path)
    scene.source = text
    return scene
