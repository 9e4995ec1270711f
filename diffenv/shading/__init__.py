"""Shading building blocks: perturbed normals (bump and normal maps) and the optics of mirrors
and dielectric interfaces, all in world coordinates."""

from .bump import HeightMap, NormalMap, SurfacePerturbation
from .optics import fresnel_dielectric, reflect, refract, total_internal_reflection

__all__ = [
    "SurfacePerturbation", "HeightMap", "NormalMap",
    "reflect", "refract", "fresnel_dielectric", "total_internal_reflection",
]
