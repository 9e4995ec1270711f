"""Environment maps: one class per parametrisation, one shared interface (see ``base``)."""

from .base import EnvironmentMap
from .cube import CubeMap
from .cylinder import CylinderMap
from .latlong import LatLongMap
from .prefilter import PrefilteredCubeMap
from .sphere import SphereMap

__all__ = ["EnvironmentMap", "CubeMap", "SphereMap", "LatLongMap", "CylinderMap", "PrefilteredCubeMap"]
