"""The fit's targets: what each image shows, checked and on the device, and how it is rendered.

A :class:`Target` is one image with the camera, lights (or light angle), pixel mask and weight
it was taken with; :func:`build_views` checks every target against the scene and turns it into
a :class:`View` (the image and mask as flat device arrays, evaluated once).

Seeds and views: iteration k renders view j with seed ``render_seed(seed, k, j)`` (SHA-256, so
decorrelated across iterations and views), its primal image with stream ``"primal"``. With
``views_per_iteration = m`` an iteration uses m distinct targets drawn by
``numpy.random.default_rng([seed, k])``: the choice depends only on (seed, k), so a resumed
fit draws the same views as an uninterrupted one.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import drjit as dr
import mitsuba as mi
import numpy as np

from .. import _checks, io
from ..render import render

__all__ = ["Target", "View", "build_views", "render_seed", "render_view", "views_of_iteration"]


@dataclass
class Target:
    """One target image and how it was taken.

    Args:
        image: ``[H, W, 3]`` linear radiance (numpy array, ``mi.TensorXf``), or an image file
            (EXR, PNG, JPEG; read linear by :func:`diffenv.io.read_image`).
        camera (int | None): index into ``scene.cameras``; ``None`` = the target's position
            in the list passed to :func:`diffenv.fit.fit`.
        light_angle (float | None): render with every light rotated about +y by this angle
            (degrees; the seed's rotating light, ``render(light_angle=...)``).
        lights (list | None): render with this light list instead of ``scene.lights``.
        mask: optional per-pixel weights ``[H, W]``, ``[H, W, 1]`` or ``[H, W, 3]`` (bool or
            float >= 0; 0 excludes a pixel), array or image file.
        weight (float): multiplies this target's loss (> 0).
    """

    image: Any
    camera: int | None = None
    light_angle: float | None = None
    lights: list | None = None
    mask: Any = None
    weight: float = 1.0


@dataclass(frozen=True)
class View:
    """A checked target on the device."""

    camera: int
    light_angle: float | None
    lights: list | None
    target: mi.Float               # flat [H·W·3], evaluated
    mask: mi.Float | None          # flat per-entry mask weights (None: all 1)
    inv_norm: mi.Float             # opaque weight / Σ mask
    shape: tuple
    weight: float                  # Target.weight (checked > 0)

    def digest(self) -> str:
        """A hash of the image, mask and weight (the checkpoint fingerprint's; a host read,
        so only fits that write checkpoints compute it)."""
        digest = hashlib.sha256(np.ascontiguousarray(self.target.numpy()))
        digest.update(b"mask:ones" if self.mask is None else
                      np.ascontiguousarray(self.mask.numpy()))
        digest.update(repr(self.weight).encode())
        return digest.hexdigest()[:16]


def _as_image(owner: str, what: str, value, linear: bool = True) -> np.ndarray:
    if isinstance(value, (str, Path)):
        path = Path(value)
        if not path.is_file():
            raise FileNotFoundError(f"{owner}: {what} file not found: '{path}'")
        return io.read_image(path, linear=linear)
    if isinstance(value, mi.TensorXf):
        return np.asarray(value.numpy(), dtype=np.float32).reshape(tuple(value.shape))
    if dr.is_array_v(value):
        raise TypeError(f"{owner}: {what} must be an mi.TensorXf, numpy array or file path, "
                        f"got {type(value).__name__}")
    return np.asarray(value)


def _camera_index(owner: str, what: str, scene, camera) -> int:
    count = len(scene.cameras)
    if not _checks.is_integer(camera) or not 0 <= camera < count:
        raise ValueError(f"{owner}: {what} is for camera {camera!r}, but the scene has "
                         f"{count} camera(s) (indices 0..{count - 1}); pass "
                         f"Target(image, camera=i) to map targets to cameras")
    return int(camera)


def _target_image(owner: str, what: str, spec: Target, expected: tuple, loss: str,
                  camera: int) -> np.ndarray:
    image = _as_image(owner, what, spec.image)
    if not np.issubdtype(image.dtype, np.floating):
        raise TypeError(f"{owner}: {what} must hold floats (linear radiance), got dtype "
                        f"{image.dtype}")
    if image.ndim == 3 and image.shape[2] == 4:
        image = image[..., :3]        # alpha is coverage, not radiance
    if image.shape != expected:
        raise ValueError(f"{owner}: {what} has shape {list(image.shape)}, but camera "
                         f"{camera} renders [H, W, 3] = {list(expected)}")
    if not np.all(np.isfinite(image)):
        bad = int(np.count_nonzero(~np.isfinite(image)))
        raise ValueError(f"{owner}: {what} holds {bad} NaN/Inf values; mask them out "
                         f"(Target(mask=...)) and replace them by finite numbers")
    if loss == "log" and np.any(image < 0):
        raise ValueError(f"{owner}: {what} has negative values; loss='log' needs "
                         f"non-negative radiance")
    return np.ascontiguousarray(image, dtype=np.float32)


def _target_mask(owner: str, what: str, mask, expected: tuple) -> np.ndarray:
    if mask is None:
        return np.ones(expected, dtype=np.float32)
    given = _as_image(owner, f"{what}.mask", mask, linear=False).astype(np.float32)
    if given.ndim == 3 and given.shape[2] in (1, 4):
        given = given[..., :1]
    if given.ndim == 2:
        given = given[..., None]
    if given.ndim != 3 or given.shape[:2] != expected[:2] or given.shape[2] not in (1, 3):
        raise ValueError(f"{owner}: {what}.mask has shape {list(given.shape)}; expected "
                         f"[{expected[0]}, {expected[1]}] (or with 1 or 3 channels)")
    if not np.all(np.isfinite(given)) or np.any(given < 0):
        raise ValueError(f"{owner}: {what}.mask must be finite and >= 0")
    mask = np.ascontiguousarray(np.broadcast_to(given, expected), dtype=np.float32)
    if float(mask.sum(dtype=np.float64)) <= 0:
        raise ValueError(f"{owner}: {what}.mask excludes every pixel")
    return mask


def _view(owner: str, scene, index: int, item, loss: str) -> View:
    spec = item if isinstance(item, Target) else Target(item)
    what = f"targets[{index}]"
    camera = _camera_index(owner, what, scene, index if spec.camera is None else spec.camera)
    sensor = scene.cameras[camera]
    expected = (int(sensor.height), int(sensor.width), 3)
    image = _target_image(owner, what, spec, expected, loss, camera)
    weight = _checks.positive(owner, f"{what}.weight", spec.weight)
    mask = _target_mask(owner, what, spec.mask, expected)
    light_angle = None if spec.light_angle is None else \
        _checks.real(owner, f"{what}.light_angle (degrees)", spec.light_angle)
    # The loss is weight · Σ mask·ρ / Σ mask; an all-ones mask is left out of the kernel.
    target = mi.Float(image.ravel())
    flat_mask = None if np.all(mask == 1) else mi.Float(mask.ravel())
    inv_norm = dr.opaque(mi.Float, weight / float(mask.sum(dtype=np.float64)))
    dr.eval(target, flat_mask)
    return View(camera, light_angle, spec.lights, target, flat_mask, inv_norm, expected,
                weight)


def build_views(owner: str, scene, targets, loss: str) -> list[View]:
    """Check ``targets`` (see :func:`diffenv.fit.fit`) against ``scene``; one view each.

    Raises:
        ValueError: wrong size, camera out of range, non-finite image, bad mask or weight.
        TypeError: not an image. FileNotFoundError: missing image or mask file.
    """
    if isinstance(targets, (str, Path, np.ndarray, mi.TensorXf, Target)):
        targets = [targets]
    targets = list(targets)
    if not targets:
        raise ValueError(f"{owner}: targets is empty; give one image per camera (or Target "
                         f"objects)")
    return [_view(owner, scene, index, item, loss) for index, item in enumerate(targets)]


def render_seed(seed: int, iteration: int, view: int, stream: str = "") -> int:
    """A 31-bit seed per (fit seed, iteration, view, stream): SHA-256, so no two share a
    pattern. ``stream`` separates the gradient render ("") from the primal one ("primal")."""
    digest = hashlib.sha256(f"diffenv-fit:{seed}:{iteration}:{view}{stream}".encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFFFFFF


def views_of_iteration(count: int, per_iteration: int | None, seed: int,
                       iteration: int) -> list[int]:
    """Indices of the views iteration ``iteration`` renders (all, or a seeded subset)."""
    if per_iteration is None or per_iteration >= count:
        return list(range(count))
    rng = np.random.default_rng([seed, iteration])
    return sorted(int(i) for i in rng.choice(count, size=per_iteration, replace=False))


def render_view(scene, view: View, spp: int, seed: int, jitter: bool = True) -> mi.TensorXf:
    """Render ``scene`` as ``view`` was taken: its camera, light angle and own lights.

    Not frozen: a fit's maps are new tensors every iteration, for which Dr.Jit's frozen
    function re-records (its "dry run" of the recording fails) — pure overhead — and a replay
    after a fit in the same process was seen to crash. One set of spp samples per pixel
    (``edges=0``): a fit averages its gradients over iterations, and silhouette pixels'
    extra sets (:mod:`diffenv.render.edges`) cost 5–80 % more time per iteration in a
    differentiable render (an evaluation split and a mixing gather and scatter in the AD
    graph) in development runs of the fit studies."""
    if view.lights is not None:
        scene = scene.replace(lights=view.lights)
    return render(scene, spp=spp, seed=seed, camera=view.camera, light_angle=view.light_angle,
                  jitter=jitter, freeze=False, edges=0)
