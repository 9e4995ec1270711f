"""Helpers for checking diffenv's gradients against central finite differences.

Used by the test-suite, and meant for anyone extending diffenv: a new map or shading model
should pass the same checks.
"""

from __future__ import annotations

from typing import Callable, Sequence

import drjit as dr
import mitsuba as mi
import numpy as np


def scalar(value) -> float:
    """A Dr.Jit scalar-like value (width 1) as a Python float (one host sync)."""
    return float(np.asarray(dr.sum(value)).ravel()[0])


def texel_gradients(f: Callable[[mi.TensorXf], mi.Float], data: np.ndarray,
                    indices: Sequence[int], h: float = 1e-2) -> tuple[np.ndarray, np.ndarray]:
    """Reverse-mode AD and central finite differences of ``sum(f(tensor))`` w.r.t. texels.

    Args:
        f: maps a ``mi.TensorXf`` (the map data) to any Dr.Jit float array; its sum is the
            objective.
        data: the texel values (numpy, float32).
        indices: flat indices into ``data`` to probe.
        h: the finite-difference step (per texel value).

    Returns:
        ``(ad, fd)``: arrays of the same length as ``indices``.
    """
    data = np.ascontiguousarray(data, dtype=np.float32)
    tensor = mi.TensorXf(data)
    dr.enable_grad(tensor)
    objective = dr.sum(f(tensor))
    dr.backward(objective)
    grad = np.asarray(dr.grad(tensor)).ravel()
    ad = grad[np.asarray(indices)]
    fd = np.empty(len(indices))
    for k, index in enumerate(indices):
        plus, minus = data.copy(), data.copy()
        plus.flat[index] += h
        minus.flat[index] -= h
        fd[k] = (scalar(f(mi.TensorXf(plus))) - scalar(f(mi.TensorXf(minus)))) / (2 * h)
    return ad, fd


def forward_gradient(f: Callable[[mi.TensorXf], mi.Float], data: np.ndarray,
                     direction: np.ndarray) -> float:
    """Forward-mode AD of ``sum(f(tensor))`` along the texel perturbation ``direction``."""
    tensor = mi.TensorXf(np.ascontiguousarray(data, dtype=np.float32))
    dr.enable_grad(tensor)
    objective = dr.sum(f(tensor))
    dr.set_grad(tensor, mi.TensorXf(np.ascontiguousarray(direction, dtype=np.float32)))
    dr.forward_to(objective)
    return scalar(dr.grad(objective))
