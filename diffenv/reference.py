"""Ground truth: the same scene rendered by Mitsuba 3's ``path`` integrator.

:func:`reference` turns a :class:`diffenv.scene.Scene` into Mitsuba scene(s) that model what
diffenv's environment-mapping renderer (:func:`diffenv.render`) approximates, renders them with
the unbiased ``path`` integrator and caches the result on disk.

Translation (every choice is stated so that a mismatch is a *documented* one)
-----------------------------------------------------------------------------
Sensor
    ``Camera.sensor_dict`` (the very sensor diffenv traces its primary rays with: ``perspective``,
    ``box`` pixel filter, ``hdrfilm`` rgb), so pixel footprints agree exactly.
Distant environment (``[reference] environment = "distant"``)
    Mitsuba's ``envmap`` emitter (mitsuba3@v3.9.1:src/emitters/envmap.cpp), ``scale`` =
    ``scene.environment_scale``. A :class:`~diffenv.maps.LatLongMap` is handed over texel for
    texel (diffenv's lat-long convention *is* Mitsuba's, conventions.md §3.2), with its
    ``to_world`` as the emitter's. Any other map is resampled with ``to_latlong(h)``,
    h = ``scene.reference.envmap_height`` (default 512, i.e. 1024 × 512 texels of 0.35°): the
    resampling is a 2×2 box filter per texel (maps/base.py), so the error it adds is a blur of
    about half a lat-long texel, below a 256-pixel camera's pixel footprint on a unit sphere
    seen at 40° (≈ 0.6° of reflected direction per pixel at the sphere's centre, growing
    towards the rim) — it does not dominate the comparison. Mitsuba 3.9 stores the emitter's
    texels as (H, W + 2, C) with halo columns; every write goes through
    :func:`set_envmap_data`, which checks that layout.
Room (``environment = "room"``)
    The environment becomes six emitting walls at half-size ``room_size`` around the map's centre
    (the world origin; diffenv maps have no centre of their own): ``rectangle`` shapes with
    ``area`` emitters whose radiance is a ``bitmap`` of the cube map's own face (a non-cube map is
    first resampled with ``to_cube``). Each rectangle's uv is aligned with the GL face's (s, t)
    (conventions.md §1.1), so a wall point's emission is the cube-map lookup in the direction of
    that point from the centre, with the same texel-centred nearest/bilinear filtering; only the
    seamless blending across face edges (half a texel wide) differs (the bitmap clamps).
Materials
    mirror → ``conductor`` with ``material = "none"`` (reflectance 1, like diffenv's mirror);
    rough_mirror → ``roughconductor`` with ``distribution = "ggx"``, the same ``alpha``,
    ``material = "none"`` and ``specular_reflectance = color``: Mitsuba then uses F = 1 times
    the reflectance, i.e. exactly diffenv's constant Fresnel F = color, with the same GGX D
    and separable Smith G (mitsuba3@v3.9.1:src/bsdfs/roughconductor.cpp, microfacet.h);
    ``sample_visible`` stays true (it changes only the noise). Neither model scatters more
    than once between microfacets, so both lose the same energy (the white furnace of
    tests/test_glossy.py). diffenv's split-sum *bias* against this unbiased estimate is what
    the glossy comparisons measure;
    glass → ``dielectric`` (``int_ior`` = ior, ``ext_ior`` = 1): a *real* two-interface
    refraction, where diffenv's refraction map has a single interface (so glass scenes measure
    that approximation); diffuse → ``diffuse`` (Lambert, albedo = color);
    phong → ``blendbsdf`` (weight ½) of ``diffuse`` (albedo 2·color) and a ``roughconductor``
    (``material = "none"``, specular_reflectance 2·specular, Beckmann α = 1/sqrt(2e + 1)).
    diffenv's phong is the normalised modified Phong lobe specular·(e + 2)/2π·cos^e of the angle
    between view and mirrored light; near its peak that angle is twice the half-vector angle,
    so it is a half-vector lobe of exponent ≈ 4e, and Walter et al. 2007 §5.2 match Phong
    exponent e_h to Beckmann α = sqrt(2/(e_h + 2)). Mitsuba has no Phong BRDF: the lobe shape
    away from its peak, shadowing-masking and the grazing-angle behaviour differ, so phong
    scenes compare highlights approximately, not exactly.
    diffuse and phong are wrapped in ``twosided`` (diffenv turns their normal toward the viewer).
Lights
    ``point`` (``intensity``) and ``directional`` (``irradiance``, ``direction`` = travel
    direction, as in Mitsuba). Mitsuba traces shadow rays and interreflections; diffenv's local
    model has neither (that difference is part of what the comparison measures).
Who lights diffuse/phong objects (diffenv's model, ``Material.lit_by``)
    The environment lights a diffuse object only if its ``lit_by`` is ``"environment"`` or
    ``"both"`` (never phong); the lights light phong and diffuse objects with ``lit_by`` =
    ``"lights"`` (the default) or ``"both"``. When some object must be dark for one of the two
    sources, light transport is split by linearity into Mitsuba scenes whose renders are summed:
    (A) the environment and every object, those not lit by the environment turned black (they
    occlude, reflect nothing), no lights; (B) the lights and every object, those not lit by
    lights turned black, no environment (only when the scene has lights). A's paths are the
    camera → (specular)* → [env-lit diffuse] → environment chains; B's are the paths from the
    lights. Paths that carry environment light off a diffuse/phong surface that diffenv does not
    light by the environment are in neither, as in diffenv. An environment-lit diffuse object
    is a plain ``diffuse`` under the ``envmap``: the path tracer also sees its self-occlusion
    and inter-reflections, which diffenv's SH irradiance lacks (none on a single convex object
    under a distant environment). Without any black object, one scene holds everything.
Bump (``[reference] bump``)
    ``"bumpmap"``: Mitsuba's ``bumpmap`` BSDF around the object's BSDF with the *same* height
    texels (a float ``bitmap``, ``raw``, bilinear, repeat, ``scale`` = HeightMap.scale),
    ``flip_invalid_normals = use_shadowing_function = False``, which is exactly the
    n' = normalize(n − ∇_s d) of diffenv's bump shading (conventions.md §4.1, §5).
    A :class:`~diffenv.shading.bump.NormalMap` becomes ``normalmap`` with the same two flags off.
    ``"displaced"``: the object (sphere or rectangle) is tessellated with Mitsuba's own uv
    parametrisation (conventions.md §4.4: sphere u = atan2(y, x)/2π, v = acos(z)/π in object
    space; rectangle uv = ((x + 1)/2, (y + 1)/2)), every vertex moved by d(u, v)·n (d evaluated
    by the very Mitsuba bitmap texture, world units, like the bump model) and given the normal
    of the displaced grid, so silhouettes and self-occlusion are real.

Caching
-------
References live in ``$DIFFENV_CACHE`` (else ``$XDG_CACHE_HOME/diffenv/references``, else
``~/.cache/diffenv/references``), never in the working directory, as ``<key>.npy`` written
atomically. The key hashes the scene's content (its source text, every dataclass field, every
map tensor's bytes and every mesh file's bytes), spp, seed, camera, the Mitsuba and Dr.Jit
versions and :data:`FORMAT_VERSION`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np

#: Bump whenever the translation above changes, so stale cached references are not reused.
FORMAT_VERSION = 3

#: Lanes per Mitsuba render pass (pixels × spp): bounds the wavefront's memory (a few hundred
#: bytes per lane in the path integrator) to a few GiB on either backend.
MAX_LANES_PER_PASS = 1 << 22

ENVIRONMENTS = ("distant", "room")
BUMPS = ("bumpmap", "displaced")
SPECULAR = ("mirror", "glass", "rough_mirror")
NONSPECULAR = ("diffuse", "phong")

#: GL cube faces (+X, −X, +Y, −Y, +Z, −Z) as (major axis, ∂d/∂sc, ∂d/∂tc): the inverse of the
#: OpenGL 4.2 face table (conventions.md §1.1), d(sc, tc) = major + sc·∂d/∂sc + tc·∂d/∂tc.
CUBE_FACE_AXES = (
    ((1, 0, 0), (0, 0, -1), (0, -1, 0)),
    ((-1, 0, 0), (0, 0, 1), (0, -1, 0)),
    ((0, 1, 0), (1, 0, 0), (0, 0, 1)),
    ((0, -1, 0), (1, 0, 0), (0, 0, -1)),
    ((0, 0, 1), (1, 0, 0), (0, -1, 0)),
    ((0, 0, -1), (-1, 0, 0), (0, -1, 0)),
)


# ------------------------------------------------------------------------------------------
#  Writing maps into Mitsuba
# ------------------------------------------------------------------------------------------

def set_envmap_data(params: mi.SceneParameters, key: str, image) -> None:
    """Write a lat-long image into an ``envmap`` emitter's ``data``, checking 3.9's layout.

    Mitsuba 3.9 exposes the emitter's texels as (H, W + 2, C): real column x at storage column
    x + 1, plus one halo column on each side that ``parameters_changed`` re-fills from the
    opposite edge (conventions.md §3.1). This writes the real columns and the halo copies and
    calls ``params.update()``.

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


def envmap_image(scene) -> tuple[np.ndarray, np.ndarray | None]:
    """The lat-long texels (H, W, 3) handed to Mitsuba's ``envmap``, and its 3×3 to_world.

    A LatLongMap is used texel for texel (same convention); any other map is resampled at
    ``scene.reference.envmap_height`` (its rotation is then already in the resampled texels).
    """
    from .maps import LatLongMap
    env = scene.environment
    if isinstance(env, LatLongMap):
        data, rotation = np.asarray(env.data, dtype=np.float32), env.to_world
    else:
        data, rotation = np.asarray(env.to_latlong(int(scene.reference.envmap_height)).data,
                                    dtype=np.float32), None
    if data.shape[-1] == 1:
        data = np.repeat(data, 3, axis=-1)   # a grey map: Mitsuba's RGB emitter wants 3 channels
    return data, rotation


def _transform(rotation: np.ndarray | None, translate=(0.0, 0.0, 0.0)) -> mi.ScalarTransform4f:
    matrix = np.eye(4)
    if rotation is not None:
        matrix[:3, :3] = rotation
    matrix[:3, 3] = translate
    return mi.ScalarTransform4f(matrix.tolist())


def envmap_dict(shape: tuple, scale: float, rotation: np.ndarray | None) -> dict:
    """An ``envmap`` emitter dict of (H, W, 3) *placeholder* texels (ones).

    The real texels are written after loading by :func:`set_envmap_data` (in
    :func:`build_scenes`), the one place that knows Mitsuba's storage layout.
    """
    return {"type": "envmap", "bitmap": mi.Bitmap(np.ones(shape, dtype=np.float32)),
            "scale": float(scale), "to_world": _transform(rotation)}


def _bitmap(data: np.ndarray, filter_type: str, wrap_mode: str) -> dict:
    """A float ``bitmap`` texture holding exactly ``data`` (no sRGB decoding, no conversion)."""
    return {"type": "bitmap", "data": mi.TensorXf(np.ascontiguousarray(data, dtype=np.float32)),
            "raw": True, "filter_type": filter_type, "wrap_mode": wrap_mode}


def room_wall_dicts(faces: np.ndarray, half_size: float, filter: str = "nearest",
                    scale: float = 1.0, center=(0.0, 0.0, 0.0), rotation=None) -> dict:
    """Six inward-emitting ``rectangle`` walls that show a cube map at finite distance.

    Wall k spans face k of a cube of half-size ``half_size`` around ``center``. A rectangle's
    local point (x, y) maps to ``center + half_size · (major + x·∂d/∂sc + y·∂d/∂tc)`` (GL table,
    :data:`CUBE_FACE_AXES`), so its uv = ((x+1)/2, (y+1)/2) is exactly the face's (s, t) and the
    bitmap texel (row ⌊t·N⌋, column ⌊s·N⌋) is the cube-map texel of that direction. The local +Z
    (the emitting side) is −major, towards the centre; all six frames are proper rotations
    (checked), so Mitsuba's normal and the winding agree.

    Args:
        faces (numpy.ndarray): (6, N, N, C) cube texels, GL order, C = 1 or 3.
        half_size (float): the room's half-size (> 0).
        filter (str): the cube map's filter, ``"nearest"`` or ``"linear"``.
        scale (float): radiance multiplier (the scene's environment_scale).
        center: the room's centre (world).
        rotation: the cube map's 3×3 to_world rotation, or None.

    Returns:
        dict: ``{"room_wall_<k>": rectangle dict}`` ready to merge into a scene dict.
    """
    faces = np.asarray(faces, dtype=np.float32)
    if faces.ndim != 4 or faces.shape[0] != 6 or faces.shape[1] != faces.shape[2]:
        raise ValueError(f"room_wall_dicts(): faces must be (6, N, N, C), got {list(faces.shape)}")
    if not half_size > 0:
        raise ValueError(f"room_wall_dicts(): half_size must be > 0, got {half_size!r}")
    if faces.shape[-1] == 1:
        faces = np.repeat(faces, 3, axis=-1)
    filter_type = {"nearest": "nearest", "linear": "bilinear"}[filter]
    rot = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    walls = {}
    for k, (major, d_sc, d_tc) in enumerate(CUBE_FACE_AXES):
        frame = np.column_stack([d_sc, d_tc, -np.asarray(major, dtype=np.float64)])
        assert np.linalg.det(frame) > 0, "GL cube faces are all equally oriented"
        matrix = np.eye(4)
        matrix[:3, :3] = rot @ frame
        matrix[:3, :3] *= half_size
        matrix[:3, 2] /= half_size          # keep the normal axis unit length (it is the normal)
        matrix[:3, 3] = np.asarray(center, dtype=np.float64) + half_size * (rot @ np.asarray(major))
        walls[f"room_wall_{k}"] = {
            "type": "rectangle",
            "to_world": mi.ScalarTransform4f(matrix.tolist()),
            "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}},
            "emitter": {"type": "area",
                        "radiance": _bitmap(faces[k] * np.float32(scale), filter_type, "clamp")},
        }
    return walls


def room_faces(scene) -> tuple[np.ndarray, str, np.ndarray | None]:
    """The cube texels (6, N, N, C), filter and rotation of a room scene's environment."""
    from .maps import CubeMap
    env = scene.environment
    if not isinstance(env, CubeMap):
        env = env.to_cube(max(int(scene.reference.envmap_height) // 2, 1))
    return np.asarray(env.data, dtype=np.float32), env.filter, \
        (None if isinstance(env, CubeMap) and np.allclose(env.to_world, np.eye(3))
         else env.to_world)


# ------------------------------------------------------------------------------------------
#  Materials and bump
# ------------------------------------------------------------------------------------------

def _rgb(value, reflectance: bool = True) -> dict:
    """A constant RGB texture. Reflectances above 1 (the doubled albedos inside ``blendbsdf``,
    which the ``rgb`` plugin rejects) become a raw one-texel bitmap instead."""
    rgb = np.broadcast_to(np.asarray(value, dtype=np.float64), 3)
    if reflectance and np.any(rgb > 1):
        return _bitmap(rgb.reshape(1, 1, 3), "nearest", "repeat")
    return {"type": "rgb", "value": [float(v) for v in rgb]}


def material_bsdf(material, black: bool = False) -> dict:
    """The Mitsuba BSDF dict closest to a diffenv :class:`~diffenv.scene.Material`.

    ``black`` turns a diffuse/phong material into a black diffuse one (used for the scene part
    in which the environment must not light such objects; see the module docstring).
    """
    kind = material.kind
    if kind == "mirror":
        return {"type": "conductor", "material": "none"}
    if kind == "rough_mirror":
        return {"type": "roughconductor", "material": "none", "distribution": "ggx",
                "alpha": float(material.alpha), "specular_reflectance": _rgb(material.color)}
    if kind == "glass":
        return {"type": "dielectric", "int_ior": float(material.ior), "ext_ior": 1.0}
    if kind in NONSPECULAR and black:
        return {"type": "diffuse", "reflectance": _rgb(0.0)}
    if kind == "diffuse":
        return {"type": "twosided", "bsdf": {"type": "diffuse",
                                             "reflectance": _rgb(material.color)}}
    if kind == "phong":
        alpha = float(1.0 / np.sqrt(2.0 * float(material.exponent) + 1.0))
        return {"type": "twosided", "bsdf": {"type": "blendbsdf", "weight": 0.5,
                "diffuse": {"type": "diffuse",
                            "reflectance": _rgb(2.0 * np.asarray(material.color, float))},
                "specular": {"type": "roughconductor", "material": "none",
                             "distribution": "beckmann", "alpha": alpha,
                             "specular_reflectance":
                                 _rgb(2.0 * np.asarray(material.specular, float))}}}
    raise ValueError(f"material_bsdf(): material kind must be one of mirror, glass, diffuse, "
                     f"phong, rough_mirror; got {kind!r}")


def height_texels(bump) -> np.ndarray:
    """A HeightMap's texels as a float32 (H, W, 1) array (what Mitsuba's bitmap stores)."""
    data = np.asarray(bump.data, dtype=np.float32)
    if data.ndim == 2:
        data = data[..., None]
    return data


def bumped_bsdf(bsdf: dict, bump) -> dict:
    """Wrap ``bsdf`` in Mitsuba's ``bumpmap`` (HeightMap) or ``normalmap`` (NormalMap).

    Both flags that diffenv's model does not have are off: ``flip_invalid_normals`` and the
    bump-terminator ``use_shadowing_function`` (both default to true in 3.9; §4.1).
    """
    from .shading.bump import HeightMap
    flags = {"flip_invalid_normals": False, "use_shadowing_function": False}
    if isinstance(bump, HeightMap):
        return {"type": "bumpmap", "scale": float(bump.scale), **flags,
                "height": _bitmap(height_texels(bump), "bilinear", "repeat"), "bsdf": bsdf}
    return {"type": "normalmap", **flags,
            "normalmap": _bitmap(np.asarray(bump.data, dtype=np.float32), "bilinear", "repeat"),
            "bsdf": bsdf}


# ------------------------------------------------------------------------------------------
#  Displaced tessellation
# ------------------------------------------------------------------------------------------

def _grid_uv(nu: int, nv: int) -> tuple[np.ndarray, np.ndarray]:
    """(nv + 1, nu + 1) grids of u and v at the vertices, both from 0 to 1 inclusive."""
    u, v = np.meshgrid(np.linspace(0.0, 1.0, nu + 1), np.linspace(0.0, 1.0, nv + 1))
    return u, v


def _evaluate_height(bump, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """scale · h(u, v) evaluated by Mitsuba's own bitmap texture (bilinear, repeat)."""
    texture = mi.load_dict(_bitmap(height_texels(bump), "bilinear", "repeat"))
    si = dr.zeros(mi.SurfaceInteraction3f, u.size)
    si.uv = mi.Point2f(u.ravel().astype(np.float32), v.ravel().astype(np.float32))
    values = np.asarray(texture.eval_1(si), dtype=np.float64)
    return float(bump.scale) * values.reshape(u.shape)


def displaced_mesh(obj, resolution: tuple[int, int] | None = None, name: str = "displaced",
                   bsdf: dict | None = None) -> mi.Mesh:
    """Tessellate a sphere or rectangle object and displace every vertex by d(u, v)·n.

    The grid follows Mitsuba's analytic uv of the shape (module docstring), positions and base
    normals are taken to world space with ``obj.to_world()``, and the displacement d = scale·h
    is in world units along the unit world normal (what the bump model differentiates). Vertex
    normals are the normals of the displaced grid (central differences in u and v, periodic in
    u for the sphere; the poles, where the grid degenerates, keep the base normal and the
    ring's mean height so the surface stays closed). Triangles are wound so that their
    geometric normal agrees with the vertex normals (what ``dielectric`` relies on).

    Args:
        obj: a :class:`~diffenv.scene.SceneObject` with ``shape`` "sphere" or "rectangle" and a
            HeightMap ``bump`` (None gives the plain tessellation).
        resolution: (nu, nv) grid cells; default 2× the height map's texels (≥ 128 × 64 for a
            sphere, ≥ 64 × 64 for a rectangle), capped at 2048 × 1024.
        name: the Mitsuba shape id.
        bsdf: the mesh's BSDF dict (None: Mitsuba's default diffuse).

    Raises:
        ValueError: another shape, or a bad resolution.
    """
    if obj.shape not in ("sphere", "rectangle"):
        raise ValueError(f"displaced_mesh(): bump = \"displaced\" supports shape \"sphere\" or "
                         f"\"rectangle\", got {obj.shape!r}; use bump = \"bumpmap\" for it")
    sphere = obj.shape == "sphere"
    if resolution is None:
        th, tw = (height_texels(obj.bump).shape[:2] if obj.bump is not None else (16, 16))
        nu = int(np.clip(2 * tw, 128 if sphere else 64, 2048))
        nv = int(np.clip(2 * th, 64, 1024))
    else:
        nu, nv = (int(r) for r in resolution)
        if nu < 3 or nv < 2:
            raise ValueError(f"displaced_mesh(): resolution must be (nu >= 3, nv >= 2), got "
                             f"{resolution!r}")
    u, v = _grid_uv(nu, nv)

    # ---- base surface in object space (conventions.md §4.4) ----
    if sphere:
        phi, theta = 2 * np.pi * u, np.pi * v
        local = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),
                          np.cos(theta)], axis=-1)
        local_n = local.copy()
    else:
        local = np.stack([2 * u - 1, 2 * v - 1, np.zeros_like(u)], axis=-1)
        local_n = np.broadcast_to(np.array([0.0, 0.0, 1.0]), local.shape)
    to_world = np.array(obj.to_world().matrix, dtype=np.float64)
    linear, offset = to_world[:3, :3], to_world[:3, 3]
    base_p = local @ linear.T + offset
    base_n = local_n @ np.linalg.inv(linear)        # (M^-T n) as row vectors
    base_n /= np.linalg.norm(base_n, axis=-1, keepdims=True)

    # ---- displacement ----
    d = np.zeros(u.shape) if obj.bump is None else _evaluate_height(obj.bump, u, v)
    if sphere:
        d[0, :] = d[0, :-1].mean()      # one height per pole: the displaced surface stays closed
        d[-1, :] = d[-1, :-1].mean()
    p = base_p + d[..., None] * base_n

    # ---- normals of the displaced grid ----
    if sphere:      # periodic in u: column nu duplicates column 0
        ring = p[:, :-1]
        p_u = np.roll(ring, -1, axis=1) - np.roll(ring, 1, axis=1)
        p_u = np.concatenate([p_u, p_u[:, :1]], axis=1)
    else:
        p_u = np.gradient(p, axis=1)
    p_v = np.gradient(p, axis=0)
    n = np.cross(p_u, p_v)
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    degenerate = length[..., 0] < 1e-12 * max(1.0, float(np.abs(p).max())) ** 2
    n = np.where(degenerate[..., None], base_n, n / np.maximum(length, 1e-30))
    n *= np.sign(np.sum(n * base_n, axis=-1, keepdims=True) + 1e-30)   # outward, either handedness
    if sphere:
        n[0, :], n[-1, :] = base_n[0, :], base_n[-1, :]

    # ---- triangles, wound along the normals ----
    index = np.arange((nv + 1) * (nu + 1)).reshape(nv + 1, nu + 1)
    a, b = index[:-1, :-1].ravel(), index[:-1, 1:].ravel()
    c, e = index[1:, :-1].ravel(), index[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, e], 1), np.stack([a, e, c], 1)])
    flat_p, flat_n = p.reshape(-1, 3), n.reshape(-1, 3)
    p0, p1, p2 = flat_p[faces[:, 0]], flat_p[faces[:, 1]], flat_p[faces[:, 2]]
    face_n = np.cross(p1 - p0, p2 - p0)
    area2 = np.linalg.norm(face_n, axis=1)
    keep = area2 > 1e-14 * max(1.0, float(np.abs(flat_p).max())) ** 2   # pole triangles vanish
    faces = faces[keep]
    flip = np.sum(face_n[keep] * flat_n[faces].mean(axis=1), axis=1) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]

    props = mi.Properties()
    if bsdf is not None:     # a Python-built mesh takes its BSDF at creation
        props["bsdf"] = mi.load_dict(bsdf)
    mesh = mi.Mesh(name, flat_p.shape[0], faces.shape[0], props, has_vertex_normals=True,
                   has_vertex_texcoords=True)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(flat_p.astype(np.float32).ravel())
    params["vertex_normals"] = mi.Float(flat_n.astype(np.float32).ravel())
    params["vertex_texcoords"] = mi.Float(np.stack([u, v], -1).astype(np.float32).ravel())
    params["faces"] = mi.UInt32(faces.astype(np.uint32).ravel())
    params.update()
    return mesh


# ------------------------------------------------------------------------------------------
#  Scene translation
# ------------------------------------------------------------------------------------------

def _check_reference_options(scene) -> None:
    ref = scene.reference
    if ref.environment not in ENVIRONMENTS:
        raise ValueError(f"reference(): [reference] environment must be one of {ENVIRONMENTS}, "
                         f"got {ref.environment!r}")
    if ref.bump not in BUMPS:
        raise ValueError(f"reference(): [reference] bump must be one of {BUMPS}, got {ref.bump!r}")
    if not (isinstance(ref.max_depth, (int, np.integer)) and (ref.max_depth >= 1
                                                              or ref.max_depth == -1)):
        raise ValueError(f"reference(): [reference] max_depth must be an integer >= 1 (or -1, "
                         f"unlimited), got {ref.max_depth!r}")


def object_dict(obj, index: int, bump_mode: str, black: bool = False) -> dict | mi.Mesh:
    """One object's Mitsuba shape (a dict, or a displaced ``mi.Mesh``) with its BSDF."""
    from .shading.bump import HeightMap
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
    if light.kind == "point":
        return {"type": "point", "position": [float(x) for x in light.position],
                "intensity": _rgb(light.intensity, reflectance=False)}
    if light.kind == "directional":
        return {"type": "directional", "direction": [float(x) for x in light.direction],
                "irradiance": _rgb(light.irradiance, reflectance=False)}
    raise ValueError(f"reference(): light kind must be 'point' or 'directional', got "
                     f"{light.kind!r}")


def scene_parts(scene, sensor: dict | None = None, exclude=(), envmap=None) -> list[dict]:
    """The Mitsuba scene dict(s) whose renders sum to the reference (module docstring).

    Args:
        scene: a diffenv Scene.
        sensor: a Mitsuba sensor dict, or a list of them, added to every part (None: none).
        exclude: indices of objects to leave out (e.g. the object a cube map is formed for).
        envmap: ``envmap_image(scene)`` if already computed (it may resample the map).

    Returns:
        list[dict]: one dict, or (environment part, lights part) when some diffuse/phong object
        must be dark for the environment or for the lights (module docstring; the lights part
        only exists with lights). A part with key ``"environment"`` still needs its texels,
        :func:`envmap_image` (``build_scenes`` writes them).
    """
    from .scene import lit_by_environment, lit_by_lights
    _check_reference_options(scene)
    kept = [obj for i, obj in enumerate(scene.objects) if i not in exclude]
    has_env = scene.environment is not None

    def dark_for_env(obj) -> bool:
        return obj.material.kind in NONSPECULAR and not lit_by_environment(obj.material)

    def dark_for_lights(obj) -> bool:
        return obj.material.kind in NONSPECULAR and not lit_by_lights(obj.material)

    split = (has_env and any(dark_for_env(o) for o in kept)) or \
        (bool(scene.lights) and any(dark_for_lights(o) for o in kept))
    max_depth = int(scene.reference.max_depth)
    if has_env and scene.reference.environment == "distant":
        image, env_rotation = envmap if envmap is not None else envmap_image(scene)

    def base(with_env: bool, with_lights: bool, dark) -> dict:
        d = {"type": "scene", "integrator": {"type": "path", "max_depth": max_depth}}
        sensors = [] if sensor is None else [sensor] if isinstance(sensor, dict) else sensor
        for k, one in enumerate(sensors):
            d[f"sensor_{k}"] = one
        for i, obj in enumerate(scene.objects):
            if i in exclude:
                continue
            d[f"object_{i}"] = object_dict(obj, i, scene.reference.bump, black=dark(obj))
        if with_env and has_env:
            if scene.reference.environment == "room":
                faces, filt, room_rotation = room_faces(scene)
                d.update(room_wall_dicts(faces, float(scene.reference.room_size), filt,
                                         float(scene.environment_scale), rotation=room_rotation))
            else:
                d["environment"] = envmap_dict(image.shape, scene.environment_scale, env_rotation)
        if with_lights:
            for k, light in enumerate(scene.lights):
                d[f"light_{k}"] = light_dict(light)
        return d

    if split:
        parts = [base(True, False, dark_for_env)] if has_env else []
        if scene.lights:
            parts.append(base(False, True, dark_for_lights))
        return parts
    return [base(True, True, lambda obj: False)]


def build_scenes(scene, sensor: dict | None = None, exclude=()) -> list[mi.Scene]:
    """:func:`scene_parts` loaded with ``mi.load_dict``, envmap texels written in."""
    envmap = None
    if scene.environment is not None and scene.reference.environment == "distant":
        envmap = envmap_image(scene)
    scenes = []
    for part in scene_parts(scene, sensor, exclude, envmap):
        loaded = mi.load_dict(part)
        if "environment" in part:
            set_envmap_data(mi.traverse(loaded), "environment.data", envmap[0])
        scenes.append(loaded)
    return scenes


# ------------------------------------------------------------------------------------------
#  Rendering in passes
# ------------------------------------------------------------------------------------------

def pass_seed(seed: int, index: int) -> int:
    """A 31-bit seed for pass ``index`` of a render seeded ``seed`` (hashed: no two passes of
    any two seeds share a sample sequence, unlike ``seed + index``)."""
    digest = hashlib.sha256(f"diffenv-reference:{int(seed)}:{int(index)}".encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFFFFFF


def render_parts(scenes: list[mi.Scene], spp: int, seed: int = 0, progress: bool = False,
                 sensor: int = 0, desc: str = "reference") -> np.ndarray:
    """Sum over ``scenes`` of their renders at ``spp`` by sensor ``sensor``, each split into
    passes of at most :data:`MAX_LANES_PER_PASS` lanes and averaged, each pass weighted by the
    spp its sampler really took (a stratified sampler may round a pass's count up, e.g.
    multijitter's 7 → 8). Returns float32 (H, W, 3)."""
    film = scenes[0].sensors()[sensor].film()
    pixels = int(film.size()[0]) * int(film.size()[1])
    per_pass = int(max(1, min(spp, MAX_LANES_PER_PASS // max(pixels, 1))))
    chunks = [per_pass] * (spp // per_pass) + ([spp % per_pass] if spp % per_pass else [])
    steps = [(p, i, n) for p in range(len(scenes)) for i, n in enumerate(chunks)]
    bar = None
    if progress and len(steps) > 1:
        from tqdm.auto import tqdm
        bar = tqdm(total=spp * len(scenes), desc=desc, unit="spp")
    sums, weights = [None] * len(scenes), [0] * len(scenes)
    try:
        for part, index, count in steps:
            image = mi.render(scenes[part], sensor=sensor, spp=count,
                              seed=pass_seed(seed, part * 100003 + index))
            taken = int(scenes[part].sensors()[sensor].sampler().sample_count())
            array = np.asarray(image, dtype=np.float64)[..., :3] * taken
            sums[part] = array if sums[part] is None else sums[part] + array
            weights[part] += taken
            if bar is not None:
                bar.update(count)
    finally:
        if bar is not None:
            bar.close()
    return sum(total / weight for total, weight in zip(sums, weights)).astype(np.float32)


# ------------------------------------------------------------------------------------------
#  Cache
# ------------------------------------------------------------------------------------------

def cache_dir() -> Path:
    """Where references are cached: $DIFFENV_CACHE, else the user cache dir (never the CWD)."""
    env = os.environ.get("DIFFENV_CACHE")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    root = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return root / "diffenv" / "references"


def _hash_value(h, value) -> None:
    """Feed a scene value (dataclass, map, tensor, array, scalar, container) into hash ``h``."""
    from .maps import EnvironmentMap
    if value is None or isinstance(value, (bool, int, float, str)):
        h.update(repr(value).encode())
    elif isinstance(value, EnvironmentMap) or hasattr(value, "data") and not isinstance(
            value, np.ndarray) and not dataclasses.is_dataclass(value):
        h.update(type(value).__name__.encode())
        for name in ("filter", "scale", "kind"):
            if hasattr(value, name):
                h.update(f"{name}={getattr(value, name)!r}".encode())
        if hasattr(value, "to_world"):
            _hash_value(h, np.asarray(value.to_world, dtype=np.float64))
        _hash_value(h, np.asarray(value.data, dtype=np.float32))
    elif dataclasses.is_dataclass(value):
        h.update(type(value).__name__.encode())
        for field in dataclasses.fields(value):
            h.update(field.name.encode())
            _hash_value(h, getattr(value, field.name))
    elif isinstance(value, (list, tuple)):
        h.update(b"[")
        for item in value:
            _hash_value(h, item)
        h.update(b"]")
    elif isinstance(value, dict):
        h.update(json.dumps(value, sort_keys=True, default=repr).encode())
    elif isinstance(value, np.ndarray) or dr.is_array_v(value):
        array = np.ascontiguousarray(np.asarray(value))
        h.update(f"{array.dtype}{array.shape}".encode())
        h.update(array.tobytes())
    else:
        h.update(repr(value).encode())


def scene_digest(scene) -> str:
    """SHA-256 of everything in ``scene`` that changes its image (module docstring, Caching)."""
    h = hashlib.sha256()
    h.update((scene.source or "").encode())
    for name in ("cameras", "objects", "environment", "environment_scale", "lights", "reference"):
        h.update(name.encode())
        _hash_value(h, getattr(scene, name))
    for obj in scene.objects:        # mesh files are referenced by path: hash their bytes
        if getattr(obj, "file", None):
            path = Path(obj.file)
            h.update(path.read_bytes() if path.is_file() else f"missing:{path}".encode())
    return h.hexdigest()


def cache_key(scene, spp: int, seed: int, camera: int) -> str:
    """The cache key of a reference render (hex SHA-256)."""
    h = hashlib.sha256()
    h.update(json.dumps({"scene": scene_digest(scene), "spp": int(spp), "seed": int(seed),
                         "camera": int(camera), "mitsuba": mi.__version__,
                         "variant": mi.variant(),
                         "drjit": dr.__version__, "format": FORMAT_VERSION,
                         "lanes": MAX_LANES_PER_PASS}, sort_keys=True).encode())
    return h.hexdigest()


def cache_path(scene, spp: int, seed: int = 0, camera: int = 0) -> Path:
    return cache_dir() / f"{cache_key(scene, spp, seed, camera)}.npy"


def _save_npy(path: Path, array: np.ndarray) -> None:
    from .io import atomic_write
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, "wb") as handle:
        np.save(handle, array)


# ------------------------------------------------------------------------------------------
#  Public entry point
# ------------------------------------------------------------------------------------------

def _check_int(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"reference(): {name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def reference(scene, spp: int | None = None, seed: int = 0, camera: int = 0, cache: bool = True,
              force: bool = False, progress: bool = False) -> mi.TensorXf:
    """Path-traced ground truth of ``scene`` seen by camera ``camera``.

    Args:
        scene (diffenv.scene.Scene): the scene (file-loaded or built in Python).
        spp (int): samples per pixel (default ``scene.reference.spp``).
        seed (int): base seed; passes use hashed seeds derived from it.
        camera (int): camera index.
        cache (bool): read/write the on-disk cache (module docstring).
        force (bool): re-render even if cached (the new result replaces the old).
        progress (bool): show a tqdm bar when the render takes several passes.

    Returns:
        mi.TensorXf: (H, W, 3) linear radiance.

    Raises:
        ValueError: bad spp/seed/camera or [reference] options.
    """
    spp = _check_int("spp", scene.reference.spp if spp is None else spp, 1)
    seed = _check_int("seed", seed, 0)
    cam = scene.camera(camera)
    path = cache_path(scene, spp, seed, camera) if cache else None
    if path is not None and path.is_file() and not force:
        return mi.TensorXf(np.load(path))
    scenes = build_scenes(scene, cam.sensor_dict(spp))
    image = render_parts(scenes, spp, seed, progress=progress)
    if path is not None:
        _save_npy(path, image)
    return mi.TensorXf(image)


__all__ = ["reference", "set_envmap_data", "room_wall_dicts", "displaced_mesh", "scene_parts",
           "build_scenes", "render_parts", "cache_key", "cache_dir", "scene_digest",
           "material_bsdf", "bumped_bsdf", "envmap_dict", "CUBE_FACE_AXES"]
