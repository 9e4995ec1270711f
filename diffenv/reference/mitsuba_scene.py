"""A diffenv :class:`~diffenv.scene.Scene` as Mitsuba scene dicts for the ``path`` integrator.

The translation models what diffenv's environment-mapping renderer approximates; each choice is
stated in the docstring of the function that makes it, so that every mismatch is documented:

* sensor: the caller's (``Camera.sensor_dict``, the sensor diffenv traces its primary rays
  with, so pixel footprints agree exactly);
* distant environment: a lat-long map as Mitsuba's ``envmap`` emitter, texel for texel
  (:func:`envmap_image`, :func:`set_envmap_data`); any other map exactly, as a
  :class:`~diffenv.reference.map_emitter.MapEmitter` (or resampled into an ``envmap`` when
  ``[reference] envmap_height`` is given, :func:`uses_envmap`); ``[reference] environment =
  "room"``: six emitting walls showing the cube map at finite distance
  (:func:`room_wall_dicts`);
* materials: :func:`material_bsdf`; bump and normal maps: :func:`bumped_bsdf`, or real
  displacement (:mod:`diffenv.reference.displacement`);
* lights: ``point`` (``intensity``) and ``directional`` (``irradiance``, ``direction`` = travel
  direction, as in Mitsuba). Mitsuba traces shadow rays and interreflections; diffenv's local
  model has neither (that difference is part of what a comparison measures);
* who lights diffuse/phong objects (``Material.lit_by``): the scene is split by linearity into
  parts whose renders sum to the reference (:func:`scene_parts`).
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np

from .. import _checks
from ..maps import CubeMap, LatLongMap
from ..maps.latlong import mitsuba_texels
from ..scene import REFERENCE_BUMPS, REFERENCE_ENVIRONMENTS, lit_by_environment, lit_by_lights
from ..scene_parts import CONVEX_SHAPES
from ..shading import HeightMap
from .displacement import displaced_mesh
from .map_emitter import map_emitter
from .textures import bitmap_dict, height_texels, rgb_dict

__all__ = ["ENVIRONMENTS", "BUMPS", "SPECULAR", "NONSPECULAR", "CUBE_FACE_AXES",
           "set_envmap_data", "envmap_image", "envmap_dict", "room_wall_dicts", "room_faces",
           "material_bsdf", "bumped_bsdf", "object_dict", "light_dict",
           "check_reference_options", "scene_parts", "build_scenes", "scene_dict",
           "envmap_height", "uses_envmap", "MAX_AUTO_ENVMAP_HEIGHT"]

ENVIRONMENTS = REFERENCE_ENVIRONMENTS
BUMPS = REFERENCE_BUMPS
SPECULAR = ("mirror", "glass", "rough_mirror")
NONSPECULAR = ("diffuse", "phong")

#: GL cube faces (+X, −X, +Y, −Y, +Z, −Z) as (major axis, ∂d/∂sc, ∂d/∂tc): the inverse of the
#: OpenGL 4.2 face table (docs/conventions.md §1.1), d(sc, tc) = major + sc·∂d/∂sc + tc·∂d/∂tc.
CUBE_FACE_AXES = (
    ((1, 0, 0), (0, 0, -1), (0, -1, 0)),
    ((-1, 0, 0), (0, 0, 1), (0, -1, 0)),
    ((0, 1, 0), (1, 0, 0), (0, 0, 1)),
    ((0, -1, 0), (1, 0, 0), (0, 0, -1)),
    ((0, 0, 1), (1, 0, 0), (0, -1, 0)),
    ((0, 0, -1), (-1, 0, 0), (0, -1, 0)),
)


# ------------------------------------------------------------------------------------------
#  Environment: distant envmap or room walls
# ------------------------------------------------------------------------------------------

def set_envmap_data(params: mi.SceneParameters, key: str, image) -> None:
    """Write a lat-long image into an ``envmap`` emitter's ``data``, checking 3.9's layout.

    Mitsuba 3.9 exposes the emitter's texels as (H, W + 2, C): real column x at storage column
    x + 1, plus one halo column on each side that ``parameters_changed`` re-fills from the
    opposite edge (docs/conventions.md §3). This writes the real columns and the halo copies
    and calls ``params.update()``.

    Args:
        params (mi.SceneParameters): ``mi.traverse`` of the emitter or of a scene holding it.
        key (str): the ``data`` key, e.g. ``"data"`` or ``"envmap.data"``.
        image (numpy.ndarray | mi.TensorXf): float texels (H, W, C) in Mitsuba's lat-long
            convention, C equal to the stored channel count.

    Raises:
        KeyError: ``key`` is not in ``params``.
        ValueError: the stored tensor is not (H, W + 2, C) for the image's (H, W, C).
    """
    if key not in params:
        raise KeyError(f"set_envmap_data(): no parameter {key!r}; envmap keys: "
                       f"{[k for k in params.keys() if k.endswith('data')]}")
    stored = tuple(params[key].shape)
    array = np.asarray(image, dtype=np.float32)
    if array.ndim != 3:
        raise ValueError(f"set_envmap_data(): image must be (H, W, C), got shape "
                         f"{list(array.shape)}")
    h, w, c = array.shape
    if stored != (h, w + 2, c):
        raise ValueError(f"set_envmap_data(): {key!r} is stored as {list(stored)}, which is not "
                         f"the (H, W + 2, C) = {[h, w + 2, c]} halo layout of Mitsuba 3.9 for "
                         f"an image of shape {[h, w, c]}; resize the emitter (or check the "
                         f"Mitsuba version: 3.8 used (H, W + 1, C))")
    padded = np.concatenate([array[:, -1:], array, array[:, :1]], axis=1)
    params[key] = mi.TensorXf(np.ascontiguousarray(padded))
    params.update()


#: Rows of a lat-long resampling chosen from the source map (:func:`envmap_height`): at
#: least 3 (Mitsuba's minimum), at most this many (an 8192 × 4096 RGB float image, 400 MB).
MAX_AUTO_ENVMAP_HEIGHT = 4096


def envmap_height(scene) -> int:
    """Rows of a lat-long (or, halved, the face size of a cube) resampling of the scene's
    environment: ``[reference] envmap_height`` if given, else twice as fine as the map's
    finest texel spacing (lat-long rows π/(H − 1) apart ≤ ``texel_angle``/2), within
    [3, :data:`MAX_AUTO_ENVMAP_HEIGHT`]."""
    if scene.reference.envmap_height is not None:
        return int(scene.reference.envmap_height)
    height = int(np.ceil(2 * np.pi / scene.environment.texel_angle)) + 1
    return int(np.clip(height, 3, MAX_AUTO_ENVMAP_HEIGHT))


def uses_envmap(scene) -> bool:
    """Whether the distant reference shows the environment with Mitsuba's ``envmap`` (a
    lat-long map, texel for texel, or any map when ``[reference] envmap_height`` asks for a
    resampling) rather than exactly, with :class:`~diffenv.reference.map_emitter.MapEmitter`."""
    return isinstance(scene.environment, LatLongMap) or \
        scene.reference.envmap_height is not None


def envmap_image(scene) -> tuple[np.ndarray, np.ndarray | None]:
    """The lat-long texels (H, W, 3) handed to Mitsuba's ``envmap``, and its 3×3 to_world.

    A :class:`~diffenv.maps.LatLongMap` is used texel for texel (diffenv's lat-long convention
    *is* Mitsuba's ``envmap.cpp``, docs/conventions.md §3; fewer than 3 rows padded as the
    emitter pads them), with its ``to_world`` as the emitter's. Any other map is resampled
    with ``to_latlong(h)``, h = :func:`envmap_height` (its rotation is then already in the
    resampled texels): the resampling is a 2×2 box filter per texel, a blur of about half a
    lat-long texel (by default the reference avoids it, :func:`uses_envmap`).
    """
    env = scene.environment
    if isinstance(env, LatLongMap):
        data, rotation = mitsuba_texels(env.data), env.to_world
    else:
        data, rotation = np.asarray(env.to_latlong(envmap_height(scene)).data,
                                    dtype=np.float32), None
    if data.shape[-1] == 1:
        data = np.repeat(data, 3, axis=-1)   # a grey map: Mitsuba's RGB emitter wants 3 channels
    return data, rotation


def _transform(rotation: np.ndarray | None) -> mi.ScalarTransform4f:
    matrix = np.eye(4)
    if rotation is not None:
        matrix[:3, :3] = rotation
    return mi.ScalarTransform4f(matrix.tolist())


def envmap_dict(shape: tuple, scale: float, rotation: np.ndarray | None,
                image: np.ndarray | None = None) -> dict:
    """An ``envmap`` emitter dict of (H, W, 3) *placeholder* texels (ones), or of ``image``.

    In :func:`build_scenes` the real texels are written after loading by
    :func:`set_envmap_data`, the one place that knows Mitsuba's storage layout;
    :func:`scene_dict` hands them over as the bitmap.
    """
    texels = np.ones(shape, dtype=np.float32) if image is None else image
    return {"type": "envmap", "bitmap": mi.Bitmap(np.ascontiguousarray(texels, np.float32)),
            "scale": float(scale), "to_world": _transform(rotation)}


def room_wall_dicts(faces: np.ndarray, half_size: float, filter: str = "nearest",
                    scale: float = 1.0, center=(0.0, 0.0, 0.0), rotation=None) -> dict:
    """Six inward-emitting ``rectangle`` walls that show a cube map at finite distance.

    Wall k spans face k of a box of half-size ``half_size`` (h, one number or one per axis of
    the map's frame) around ``center``. A rectangle's local point (x, y) maps to
    ``center + h ∘ (major + x·∂d/∂sc + y·∂d/∂tc)`` (GL table,
    :data:`CUBE_FACE_AXES`), so its uv = ((x+1)/2, (y+1)/2) is exactly the face's (s, t) and the
    bitmap texel (row ⌊t·N⌋, column ⌊s·N⌋) is the cube-map texel of that direction, with the
    same texel-centred nearest/bilinear filtering; only the seamless blending across face edges
    (half a texel wide) differs (the bitmap clamps). The local +Z (the emitting side) is
    −major, towards the centre; all six frames are proper rotations (checked), so Mitsuba's
    normal and the winding agree.

    Args:
        faces (numpy.ndarray): (6, N, N, C) cube texels, GL order, C = 1 or 3.
        half_size (float | sequence): the room's half-size (> 0), or one per axis (a box).
        filter (str): the cube map's filter, ``"nearest"`` or ``"linear"``.
        scale (float): radiance multiplier (the scene's environment_scale).
        center: the room's centre (world).
        rotation: the cube map's 3×3 to_world rotation, or None.

    Returns:
        dict: ``{"room_wall_<k>": rectangle dict}`` ready to merge into a scene dict.
    """
    owner = "room_wall_dicts()"
    faces = np.asarray(faces, dtype=np.float32)
    if faces.ndim != 4 or faces.shape[0] != 6 or faces.shape[1] != faces.shape[2]:
        raise ValueError(f"{owner}: faces must be (6, N, N, C), got {list(faces.shape)}")
    half = np.array([_checks.positive(owner, "half_size", h)
                     for h in np.broadcast_to(np.asarray(half_size, dtype=object), (3,))])
    filter_type = {"nearest": "nearest", "linear": "bilinear"}[
        _checks.choice(owner, "filter", filter, ("nearest", "linear"))]
    if faces.shape[-1] == 1:
        faces = np.repeat(faces, 3, axis=-1)
    rot = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    walls = {}
    for k, (major, d_sc, d_tc) in enumerate(CUBE_FACE_AXES):
        frame = np.column_stack([d_sc, d_tc, -np.asarray(major, dtype=np.float64)])
        assert np.linalg.det(frame) > 0, "GL cube faces are all equally oriented"
        scaled = np.diag(half) @ frame
        scaled[:, 2] = frame[:, 2]          # keep the normal axis unit length (it is the normal)
        matrix = np.eye(4)
        matrix[:3, :3] = rot @ scaled
        matrix[:3, 3] = np.asarray(center, dtype=np.float64) + rot @ (half * np.asarray(major))
        walls[f"room_wall_{k}"] = {
            "type": "rectangle",
            "to_world": mi.ScalarTransform4f(matrix.tolist()),
            "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}},
            "emitter": {"type": "area", "radiance": bitmap_dict(faces[k] * np.float32(scale),
                                                                filter_type, "clamp")},
        }
    return walls


def room_faces(scene) -> tuple[np.ndarray, str, np.ndarray | None]:
    """The cube texels (6, N, N, C), filter and rotation of a room scene's environment.

    The walls stand at half-size ``room_size`` around the world origin (diffenv maps have no
    centre of their own); a non-cube map is first resampled with ``to_cube``.
    """
    env = scene.environment
    if not isinstance(env, CubeMap):
        env = env.to_cube(max(envmap_height(scene) // 2, 1))
    return np.asarray(env.data, dtype=np.float32), env.filter, \
        (None if isinstance(env, CubeMap) and np.allclose(env.to_world, np.eye(3))
         else env.to_world)


def environment_dicts(scene, envmap=None) -> dict:
    """The environment's emitters: six room walls, one ``envmap`` with placeholder texels
    (:func:`uses_envmap`), or one :class:`~diffenv.reference.map_emitter.MapEmitter`.

    Args:
        scene: a diffenv Scene.
        envmap: ``envmap_image(scene)`` if already computed (it may resample the map).

    Returns:
        dict: entries to merge into a scene dict (empty without an environment).
    """
    if scene.environment is None:
        return {}
    if scene.reference.environment == "room" and scene.environment_proxy is not None:
        from .proxy_room import proxy_room_dicts        # the walls are the proxy's surface
        return proxy_room_dicts(scene)
    if scene.reference.environment == "room":
        faces, filter_name, rotation = room_faces(scene)
        return room_wall_dicts(faces, float(scene.reference.room_size), filter_name,
                               float(scene.environment_scale), rotation=rotation)
    if not uses_envmap(scene):
        return {"environment": map_emitter(scene.environment, float(scene.environment_scale))}
    image, rotation = envmap if envmap is not None else envmap_image(scene)
    return {"environment": envmap_dict(image.shape, scene.environment_scale, rotation)}


# ------------------------------------------------------------------------------------------
#  Materials, bump, objects, lights
# ------------------------------------------------------------------------------------------

def material_bsdf(material, black: bool = False) -> dict:
    """The Mitsuba BSDF dict closest to a diffenv :class:`~diffenv.scene.Material`.

    * mirror → ``twosided`` ``conductor`` with ``material = "none"`` (reflectance 1): a mirror
      reflects on both sides in both renderers (a bare ``conductor`` is black from behind,
      which would show the inside of an open mirror cylinder black).
    * rough_mirror → ``roughconductor``, ``distribution = "ggx"``, the same ``alpha``,
      ``material = "none"`` and ``specular_reflectance = color``: Mitsuba then uses F = 1 times
      the reflectance, i.e. exactly diffenv's constant Fresnel F = color, with the same GGX D
      and separable Smith G (Mitsuba's ``roughconductor.cpp``, ``microfacet.h``);
      ``sample_visible`` stays true (it changes only the noise). Neither model scatters more
      than once between microfacets, so both lose the same energy; diffenv's split-sum bias
      against this unbiased estimate is what glossy comparisons measure.
    * glass → ``dielectric`` (``int_ior`` = ior, ``ext_ior`` = 1): a real two-interface
      refraction, where diffenv's refraction map has a single interface.
    * diffuse → ``diffuse`` (Lambert, albedo = color).
    * phong → ``blendbsdf`` (weight ½) of ``diffuse`` (albedo 2·color) and a
      ``roughconductor`` (``material = "none"``, specular_reflectance 2·specular, Beckmann
      α = 1/sqrt(2e + 1)). diffenv's phong lobe specular·(e + 2)/2π·cos^e is taken about the
      mirrored light; near its peak that angle is twice the half-vector angle, so it is a
      half-vector lobe of exponent ≈ 4e, and Walter et al. 2007 §5.2 match Phong exponent e_h
      to Beckmann α = sqrt(2/(e_h + 2)). The lobe away from its peak, shadowing-masking and
      grazing angles differ: phong highlights compare approximately, not exactly.
    * diffuse and phong are wrapped in ``twosided`` (diffenv turns their normal toward the
      viewer).

    Args:
        material: the diffenv material.
        black (bool): turn a diffuse/phong material into a black diffuse one (the scene part
            in which a source must not light such objects, :func:`scene_parts`).
    """
    kind = material.kind
    if kind == "mirror":
        return {"type": "twosided", "bsdf": {"type": "conductor", "material": "none"}}
    if kind == "rough_mirror":
        return {"type": "roughconductor", "material": "none", "distribution": "ggx",
                "alpha": float(material.alpha), "specular_reflectance": rgb_dict(material.color)}
    if kind == "glass":
        return {"type": "dielectric", "int_ior": float(material.ior), "ext_ior": 1.0}
    if kind in NONSPECULAR and black:
        return {"type": "diffuse", "reflectance": rgb_dict(0.0)}
    if kind == "diffuse":
        return {"type": "twosided", "bsdf": {"type": "diffuse",
                                             "reflectance": rgb_dict(material.color)}}
    if kind == "phong":
        alpha = float(1.0 / np.sqrt(2.0 * float(material.exponent) + 1.0))
        return {"type": "twosided", "bsdf": {"type": "blendbsdf", "weight": 0.5,
                "diffuse": {"type": "diffuse",
                            "reflectance": rgb_dict(2.0 * np.asarray(material.color, float))},
                "specular": {"type": "roughconductor", "material": "none",
                             "distribution": "beckmann", "alpha": alpha,
                             "specular_reflectance":
                                 rgb_dict(2.0 * np.asarray(material.specular, float))}}}
    raise ValueError(f"material_bsdf(): material kind must be one of mirror, glass, diffuse, "
                     f"phong, rough_mirror; got {kind!r}")


def bumped_bsdf(bsdf: dict, bump) -> dict:
    """Wrap ``bsdf`` in Mitsuba's ``bumpmap`` (HeightMap) or ``normalmap`` (NormalMap).

    ``bumpmap`` gets the *same* height texels (a raw float bitmap, bilinear, repeat, ``scale``
    = HeightMap.scale), which is exactly the n' = normalize(n − ∇_s d) of diffenv's bump
    shading (docs/conventions.md §5.1). Both flags that diffenv's model does not have are off:
    ``flip_invalid_normals`` and the bump-terminator ``use_shadowing_function`` (both default
    to true in 3.9; docs/conventions.md §5.4).
    """
    flags = {"flip_invalid_normals": False, "use_shadowing_function": False}
    if isinstance(bump, HeightMap):
        return {"type": "bumpmap", "scale": float(bump.scale), **flags,
                "height": bitmap_dict(height_texels(bump), "bilinear", "repeat"), "bsdf": bsdf}
    return {"type": "normalmap", **flags,
            "normalmap": bitmap_dict(np.asarray(bump.data, dtype=np.float32), "bilinear",
                                     "repeat"),
            "bsdf": bsdf}


def object_dict(obj, index: int, bump_mode: str, black: bool = False) -> dict | mi.Mesh:
    """One object's Mitsuba shape (a dict, or a displaced ``mi.Mesh``) with its BSDF."""
    bsdf = material_bsdf(obj.material, black=black)
    bump = obj.bump
    if bump is not None and bump_mode == "displaced" and isinstance(bump, HeightMap):
        return displaced_mesh(obj, name=f"object_{index}", bsdf=bsdf)
    shape = dict(obj.shape_dict())
    if bump is not None and not (black and obj.material.kind in NONSPECULAR):
        bsdf = bumped_bsdf(bsdf, bump)
    shape["bsdf"] = bsdf
    return shape


def light_dict(light) -> dict:
    """A diffenv light as Mitsuba's ``point`` or ``directional`` emitter."""
    if light.kind == "point":
        return {"type": "point", "position": [float(x) for x in light.position],
                "intensity": rgb_dict(light.intensity, reflectance=False)}
    if light.kind == "directional":
        return {"type": "directional", "direction": [float(x) for x in light.direction],
                "irradiance": rgb_dict(light.irradiance, reflectance=False)}
    raise ValueError(f"reference(): light kind must be 'point' or 'directional', got "
                     f"{light.kind!r}")


# ------------------------------------------------------------------------------------------
#  Scene parts
# ------------------------------------------------------------------------------------------

def max_depth(scene) -> int:
    """The path tracer's ``max_depth``: ``[reference] max_depth``, by default the scene's
    ``bounces + 1`` (a path of ``bounces`` surface hits and the segment that leaves the last),
    or 2 when no path can meet a second surface (:func:`single_hit_scene`)."""
    depth = scene.reference.max_depth
    if depth is not None:
        return int(depth)
    return 2 if single_hit_scene(scene) else int(scene.bounces) + 1


def single_hit_scene(scene) -> bool:
    """Whether every light path of the reference meets one surface at most: one opaque object
    of a convex or planar shape (its reference geometry: a displaced bump is a mesh).

    A longer path then only follows a ray that re-enters the object, and the light it brings
    back is an artefact: with a bump or normal map, Mitsuba's ``bumpmap`` lets a ray through
    the closed surface wherever the shading normal leans past the geometric one (two-sided
    BSDFs scatter it to the other side), so light leaks into a closed sphere and out again
    (docs/conventions.md §5.4)."""
    if len(scene.objects) != 1:
        return False
    (obj,) = scene.objects
    displaced = obj.bump is not None and scene.reference.bump == "displaced"
    return obj.shape in CONVEX_SHAPES and obj.material.kind != "glass" and not displaced


def check_reference_options(scene) -> None:
    """Refuse unknown ``[reference]`` options (the scene's own check, naming the option)."""
    scene.reference.validate("reference()")


def _dark_for_environment(obj) -> bool:
    return obj.material.kind in NONSPECULAR and not lit_by_environment(obj.material)


def _dark_for_lights(obj) -> bool:
    return obj.material.kind in NONSPECULAR and not lit_by_lights(obj.material)


def _never_dark(obj) -> bool:
    return False


def _part(scene, sensors: list, exclude, dark, emitters: dict, with_lights: bool) -> dict:
    """One Mitsuba scene dict: sensors, the objects (those ``dark(obj)`` black), emitters."""
    part = {"type": "scene",
            "integrator": {"type": "path", "max_depth": max_depth(scene)}}
    for k, sensor in enumerate(sensors):
        part[f"sensor_{k}"] = sensor
    for i, obj in enumerate(scene.objects):
        if i not in exclude:
            part[f"object_{i}"] = object_dict(obj, i, scene.reference.bump, black=dark(obj))
    part.update(emitters)
    if with_lights:
        for k, light in enumerate(scene.lights):
            part[f"light_{k}"] = light_dict(light)
    return part


def scene_parts(scene, sensor: dict | None = None, exclude=(), envmap=None) -> list[dict]:
    """The Mitsuba scene dict(s) whose renders sum to the reference.

    diffenv's environment lights a diffuse object only if its ``lit_by`` is ``"environment"``
    or ``"both"`` (never phong); the lights light phong and diffuse objects with ``lit_by`` =
    ``"lights"`` (the default) or ``"both"``. When some object must be dark for one of the two
    sources, light transport is split by linearity into parts whose renders are summed:
    (A) the environment and every object, those not lit by the environment black (they occlude
    and reflect nothing), no lights; (B) the lights and every object, those not lit by lights
    black, no environment (only with lights). Paths that carry environment light off a surface
    diffenv does not light by the environment are in neither, as in diffenv. An environment-lit
    diffuse object is a plain ``diffuse`` under the ``envmap``: the path tracer also sees its
    self-occlusion and inter-reflections, which diffenv's SH irradiance lacks (none on a single
    convex object under a distant environment). Without a black object, one part holds all.

    Args:
        scene: a diffenv Scene.
        sensor: a Mitsuba sensor dict, or a list of them, added to every part (None: none).
        exclude: indices of objects to leave out (e.g. the object a cube map is formed for).
        envmap: ``envmap_image(scene)`` if already computed (it may resample the map).

    Returns:
        list[dict]: one dict, or (environment part, lights part); a part with key
        ``"environment"`` still needs its texels (:func:`build_scenes` writes them).
    """
    check_reference_options(scene)
    kept = [obj for i, obj in enumerate(scene.objects) if i not in exclude]
    has_env = scene.environment is not None
    sensors = [] if sensor is None else [sensor] if isinstance(sensor, dict) else list(sensor)
    emitters = environment_dicts(scene, envmap)
    split = (has_env and any(_dark_for_environment(o) for o in kept)) or \
        (bool(scene.lights) and any(_dark_for_lights(o) for o in kept))
    if not split:
        return [_part(scene, sensors, exclude, _never_dark, emitters, with_lights=True)]
    parts = [_part(scene, sensors, exclude, _dark_for_environment, emitters, with_lights=False)
             ] if has_env else []
    if scene.lights:
        parts.append(_part(scene, sensors, exclude, _dark_for_lights, {}, with_lights=True))
    return parts


def build_scenes(scene, sensor: dict | None = None, exclude=()) -> list[mi.Scene]:
    """:func:`scene_parts` loaded with ``mi.load_dict``, envmap texels written in."""
    envmap = _envmap_texels(scene)
    scenes = []
    for part in scene_parts(scene, sensor, exclude, envmap):
        loaded = mi.load_dict(part)
        if isinstance(part.get("environment"), dict):
            set_envmap_data(mi.traverse(loaded), "environment.data", envmap[0])
        scenes.append(loaded)
    return scenes


def _envmap_texels(scene):
    """``envmap_image(scene)`` when the reference hands Mitsuba an ``envmap``, else None."""
    if scene.environment is not None and scene.reference.environment == "distant" and \
            uses_envmap(scene):
        return envmap_image(scene)
    return None


def scene_dict(scene, camera: int = 0, spp: int | None = None) -> dict:
    """The one Mitsuba scene dict the reference renders for ``camera`` (``mi.load_dict``
    loads it as is: an ``envmap`` holds its texels as its bitmap).

    Raises:
        ValueError: the scene needs two summed parts (:func:`scene_parts`: a diffuse or phong
            object that only the lights, or only the environment, may light).
    """
    sensor = scene.camera(camera).sensor_dict(scene.reference.spp if spp is None else spp)
    envmap = _envmap_texels(scene)
    parts = scene_parts(scene, sensor, envmap=envmap)
    if len(parts) != 1:
        raise ValueError("Scene.to_mitsuba(): this scene's reference is the sum of two Mitsuba "
                         "scenes (a diffuse or phong object is lit by the lights or the "
                         "environment only, lit_by); diffenv.reference.scene_parts gives both")
    part = parts[0]
    if isinstance(part.get("environment"), dict):
        image, rotation = envmap
        part["environment"] = envmap_dict(image.shape, scene.environment_scale, rotation, image)
    return part
