"""The scene model: cameras, objects, an environment and lights, as one :class:`Scene`.

A :class:`Scene` holds cameras, objects (a Mitsuba shape, a diffenv material, an optional bump
map), an optional environment map and optional lights; its parts are the dataclasses of
:mod:`diffenv.scene_parts`, re-exported here. Scene files become scenes through
:mod:`diffenv.scene_toml`; scenes built in Python are the same objects. :meth:`Scene.validate`
checks every part (the one copy of the value checks that both paths go through; the file
parser adds only what a file needs: unknown keys, types). :meth:`Scene.replace` gives a changed
shallow copy (other lights, environment or map texels) without touching the original, and
:meth:`Scene.parameter` finds a map by its name (``"environment"``, ``"objects.<i>.bump"``).

The environment is optional (``None`` is black). It lights mirrors, glass, rough mirrors,
misses and diffuse objects with ``lit_by`` ``"environment"`` or ``"both"``; lights light phong
materials and diffuse objects with ``lit_by`` ``"lights"`` (default) or ``"both"``.
"""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass, field
from typing import Any

import mitsuba as mi

from . import _checks
from ._checks import is_integer
from .scene_parts import (ALPHA_RANGE, ESTIMATORS, FAR_CLIP, FOV_RANGE, INTERFACES, LIGHTS,
                          LIT_BY, MATERIAL_PARAMS, MATERIALS, MESH_EXTENSIONS, NEAR_CLIP,
                          REFERENCE_BUMPS, REFERENCE_ENVIRONMENTS, SHAPES, Camera, Light,
                          Material, Reference, SceneObject, _checked, check_environment_scale,
                          lit_by_environment, lit_by_lights)
from .errors import SceneError

__all__ = ["Scene", "Camera", "Material", "Light", "SceneObject", "Reference", "SceneError",
           "MATERIALS", "MATERIAL_PARAMS", "SHAPES", "LIGHTS", "LIT_BY", "ALPHA_RANGE",
           "FOV_RANGE", "REFERENCE_ENVIRONMENTS", "REFERENCE_BUMPS", "INTERFACES", "ESTIMATORS",
           "MESH_EXTENSIONS", "NEAR_CLIP", "FAR_CLIP", "check_environment_scale",
           "lit_by_environment", "lit_by_lights"]


# "objects.<i>.bump", or "objects[<i>].bump" as the scene's error messages spell the key.
_BUMP_PARAMETER = re.compile(r"objects(?:\.(\d+)|\[(\d+)\])\.bump")
_KEEP = object()


@dataclass
class Scene:
    """Cameras, objects, an optional environment map and optional lights.

    ``environment`` (a :class:`~diffenv.maps.base.EnvironmentMap` or ``None`` = black) and each
    object's ``bump`` are plain attributes; :func:`diffenv.render` reads them at call time.
    ``environment_proxy`` (a :class:`~diffenv.maps.proxy.Proxy` or ``None`` = distant) is the
    surface the map lies on; ``bounces`` the most surface hits a camera path makes;
    ``estimator`` how rough mirrors and environment-lit diffuse objects are shaded
    (:data:`ESTIMATORS`: ``"unbiased"`` Monte Carlo, or the ``"prefiltered"`` one-lookup preview).
    """

    cameras: list
    objects: list
    environment: Any = None
    environment_scale: float = 1.0
    lights: list = field(default_factory=list)
    reference: Reference = field(default_factory=Reference)
    bounces: int = 8
    environment_proxy: Any = None
    estimator: str = "unbiased"
    path: str | None = None
    source: str | None = None

    def __post_init__(self):
        # One holder shared by every copy that replace() makes: copies with the same geometry
        # reuse one Mitsuba scene instead of each loading its own, and only one is kept alive
        # (every live Mitsuba scene slows Mitsuba down).
        self._mitsuba_cache: dict = {}

    def validate(self, owner: str = "Scene.validate()") -> None:
        """Check every value of the scene (the same checks a scene file goes through).

        Args:
            owner (str): who asks, the start of the message (e.g. ``"render()"``).

        Raises:
            SceneError: the first bad value, named by its key (``cameras[0].fov``,
                ``objects[1].material.alpha``, ``lights[0]``, ``environment_scale`` ...).
        """
        for index, camera in enumerate(self.cameras):
            camera.validate(owner, f"cameras[{index}]")
        for index, obj in enumerate(self.objects):
            obj.validate(owner, f"objects[{index}]")
        for index, light in enumerate(self.lights):
            light.validate(owner, f"lights[{index}]")
        check_environment_scale(owner, "environment_scale", self.environment_scale)
        self.reference.validate(owner, "reference")
        _checked(_checks.count, owner, "bounces", self.bounces)
        _checked(_checks.choice, owner, "estimator", self.estimator, ESTIMATORS)
        if self.environment_proxy is not None:
            self.environment_proxy.validate(owner, "environment.proxy")

    def camera(self, index: int) -> Camera:
        """Camera ``index``; ValueError naming the valid range otherwise."""
        if not is_integer(index) or not 0 <= index < len(self.cameras):
            raise ValueError(f"Scene.camera(): camera index must be an integer in "
                             f"[0, {len(self.cameras) - 1}] (the scene has {len(self.cameras)} "
                             f"camera(s)), got {index!r}")
        return self.cameras[int(index)]

    # ---- named maps and overrides -----------------------------------------------------

    def parameter_names(self) -> list[str]:
        """Names of the maps this scene has: ``"environment"``, ``"objects.<i>.bump"``."""
        names = ["environment"] if self.environment is not None else []
        names += [f"objects.{i}.bump" for i, obj in enumerate(self.objects)
                  if obj.bump is not None]
        return names

    def parameter(self, name: str):
        """The map named ``name``: the environment map or an object's height/normal map.

        Args:
            name (str): ``"environment"`` or ``"objects.<i>.bump"`` (also ``"objects[<i>].bump"``,
                the spelling of the scene's error messages).

        Returns:
            EnvironmentMap | HeightMap | NormalMap: the scene's own object (not a copy).

        Raises:
            ValueError: unknown name, object index out of range, or no map there.
        """
        return self.locate_parameter(name)[0]

    def locate_parameter(self, name: str) -> tuple[Any, int | None]:
        """(map, object index) of a parameter name (as :meth:`parameter` takes it); the index
        is None for the environment."""
        from .maps import EnvironmentMap
        from .shading.bump import SurfacePerturbation

        owner = "Scene.parameter()"
        hint = f"available in this scene: {', '.join(self.parameter_names()) or 'none'}"
        if name == "environment":
            if not isinstance(self.environment, EnvironmentMap):
                raise ValueError(f"{owner}: parameter 'environment': the scene has no "
                                 f"environment map; {hint}")
            return self.environment, None
        match = _BUMP_PARAMETER.fullmatch(name) if isinstance(name, str) else None
        if match is None:
            raise ValueError(f"{owner}: unknown parameter name {name!r}; names are "
                             f"'environment' and 'objects.<i>.bump'; {hint}")
        index = int(match.group(1) or match.group(2))
        if index >= len(self.objects):
            raise ValueError(f"{owner}: parameter {name!r}: object index {index} out of range "
                             f"(the scene has {len(self.objects)} objects); {hint}")
        bump = self.objects[index].bump
        if not isinstance(bump, SurfacePerturbation):
            raise ValueError(f"{owner}: parameter {name!r}: object {index} has no bump map; "
                             f"{hint}")
        return bump, index

    def replace(self, *, lights=None, environment=_KEEP, parameters: dict | None = None
                ) -> Scene:
        """A shallow copy of the scene with some parts replaced; this scene is not changed.

        Args:
            lights (list[Light] | None): the copy's lights (``[]``: none); None keeps them.
            environment (EnvironmentMap | None): the copy's environment map (None: black);
                left out, the copy keeps this scene's.
            parameters (dict[str, tensor] | None): new texels for named maps
                (:meth:`parameter` names), applied after ``environment``. Each named map is
                replaced by a shallow copy of itself that shares everything but ``data``
                (assigning ``data`` checks the tensor's shape as usual).

        Returns:
            Scene: the copy; cameras, materials, unnamed maps and the Mitsuba scene are shared.

        Raises:
            ValueError: a parameter name :meth:`parameter` does not know, or texels of the
                wrong shape.
        """
        scene = copy.copy(self)
        if lights is not None:
            scene.lights = list(lights)
        if environment is not _KEEP:
            scene.environment = environment
        for name, data in (parameters or {}).items():
            original, index = scene.locate_parameter(name)
            changed = copy.copy(original)
            changed.data = data
            if index is None:
                scene.environment = changed
                continue
            if scene.objects is self.objects:
                scene.objects = list(self.objects)
            if scene.objects[index] is self.objects[index]:
                scene.objects[index] = copy.copy(self.objects[index])
            scene.objects[index].bump = changed
        return scene

    def to_mitsuba(self, camera: int = 0, spp: int | None = None) -> dict:
        """The Mitsuba scene dict :func:`diffenv.reference` renders for ``camera`` (its
        sensor at ``spp``, default ``reference.spp``), ready for ``mi.load_dict``;
        :func:`diffenv.scene_from_mitsuba` reads it back. See
        :func:`diffenv.reference.mitsuba_scene.scene_dict` (a scene whose reference sums two
        parts raises ValueError)."""
        from .reference.mitsuba_scene import scene_dict
        return scene_dict(self, camera, spp)

    def mitsuba_scene(self) -> mi.Scene:
        """The Mitsuba scene of the objects' shapes only (ids ``object_<i>``), for ray casting.

        Cached; rebuilt when an object's shape, transform or file, or the Mitsuba variant,
        changes (arrays of another backend cannot be used).
        """
        key = (mi.variant(), tuple(obj._geometry_key() for obj in self.objects))
        cache = self._mitsuba_cache
        if key not in cache:
            description = {"type": "scene"}
            for index, obj in enumerate(self.objects):
                description[f"object_{index}"] = obj.shape_dict()
            cache.clear()
            cache[key] = mi.load_dict(description)
        return cache[key]

    @property
    def has_mitsuba_scene(self) -> bool:
        """Whether :meth:`mitsuba_scene` has been built (the closed-form path never builds it)."""
        return bool(self._mitsuba_cache)
