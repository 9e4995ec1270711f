"""The on-disk cache of reference renders.

References live in ``$DIFFENV_CACHE`` (else ``$XDG_CACHE_HOME/diffenv/references``, else
``~/.cache/diffenv/references``), never in the working directory, as ``<key>.npy`` written
atomically. The key hashes the scene's content (its source text, every dataclass field, every
map tensor's bytes and every mesh file's bytes), spp, seed, camera, the path depth, the Mitsuba
variant and version, the Dr.Jit version, the pass size and :data:`FORMAT_VERSION`.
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

from ..maps import EnvironmentMap
from .mitsuba_scene import max_depth
from .passes import MAX_LANES_PER_PASS

__all__ = ["FORMAT_VERSION", "cache_dir", "scene_digest", "cache_key", "cache_path",
           "save_npy"]

#: Bump whenever the scene translation changes, so stale cached references are not reused.
# 4: mirrors two-sided, max_depth = bounces + 1, proxy rooms; 5: exact map emitter;
# 6: max_depth 2 for a lone convex opaque object, and the path depth in the key
FORMAT_VERSION = 6


def cache_dir() -> Path:
    """Where references are cached: $DIFFENV_CACHE, else the user cache dir (never the CWD)."""
    env = os.environ.get("DIFFENV_CACHE")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    root = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return root / "diffenv" / "references"


def _is_texture(value) -> bool:
    """A map or bump object: something with ``data`` that is neither an array nor a dataclass."""
    return isinstance(value, EnvironmentMap) or hasattr(value, "data") and not isinstance(
        value, np.ndarray) and not dataclasses.is_dataclass(value)


def _hash_texture(h, value) -> None:
    h.update(type(value).__name__.encode())
    for name in ("filter", "scale", "kind"):
        if hasattr(value, name):
            h.update(f"{name}={getattr(value, name)!r}".encode())
    if hasattr(value, "to_world"):
        _hash_value(h, np.asarray(value.to_world, dtype=np.float64))
    _hash_value(h, np.asarray(value.data, dtype=np.float32))


def _hash_value(h, value) -> None:
    """Feed a scene value (dataclass, map, tensor, array, scalar, container) into hash ``h``."""
    if value is None or isinstance(value, (bool, int, float, str)):
        h.update(repr(value).encode())
    elif _is_texture(value):
        _hash_texture(h, value)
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
    """SHA-256 of everything in ``scene`` that changes its image (module docstring)."""
    h = hashlib.sha256()
    h.update((scene.source or "").encode())
    for name in ("cameras", "objects", "environment", "environment_scale", "lights", "reference",
                 "bounces", "environment_proxy"):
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
                         "camera": int(camera), "max_depth": max_depth(scene),
                         "mitsuba": mi.__version__,
                         "variant": mi.variant(),
                         "drjit": dr.__version__, "format": FORMAT_VERSION,
                         "lanes": MAX_LANES_PER_PASS}, sort_keys=True).encode())
    return h.hexdigest()


def cache_path(scene, spp: int, seed: int = 0, camera: int = 0) -> Path:
    """The file that caches the reference of ``scene`` at these settings."""
    return cache_dir() / f"{cache_key(scene, spp, seed, camera)}.npy"


def save_npy(path: Path, array: np.ndarray) -> None:
    """Write ``array`` to ``path`` atomically (the folder is created)."""
    from ..io import atomic_write
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, "wb") as handle:
        np.save(handle, array)
