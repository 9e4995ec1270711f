"""Which texels of a map the scene's cameras see: the support of the render's gradient.

:func:`texel_coverage` renders every chosen camera once with the map's tensor grad-enabled
(a copy of the scene with that tensor replaced, :meth:`diffenv.scene.Scene.replace`; the
scene itself is not touched), back-propagates the sum of the images and keeps the texels whose
gradient is non-zero, or above a fraction of the largest one. Fits and experiments score their
error over these texels: the others are not observable from the views.

:func:`step_scales` is what :func:`diffenv.fit.fit` does with coverage. Adam divides each
texel's step by the root of its own squared-gradient average, so a texel that a few samples
see now and then takes steps as large as a well-seen one, driven by little data: a noise walk
(lat-long pole rows; Kingma & Ba 2015, §2.1: the step is ≈ lr whatever the gradient's
size). The fit scales texel i's step by s_i = min(1, √F_i / (floor · median √F)), where F_i
estimates the diagonal of the Gauss–Newton matrix Σ_pixels (∂x_p/∂θ_i)² (the information the
targets hold about the texel, for the L2 loss) by Hutchinson's estimator: the squared gradient
of Σ_p r_p·x_p for random signs r_p (Hutchinson 1990, "A stochastic estimator of the trace of
the influence matrix"; Bekas et al. 2007 for the diagonal).

:func:`probe` renders each sign vector twice with independent samples: the squares give F,
the products of the two gradients E[g¹_i·g²_j] = Σ_p E[J_pi]·E[J_pj], the information of the
*expected* image, and from it the contrast ρ_i = Σ_j (E J_i − E J_j)² / Σ_j (|E J_i|² +
|E J_j|²) over the 4-neighbours j: 3/4 (:data:`POINT_CONTRAST`) for point footprints, → 0 as
a footprint spans more texels, whose ± pattern no expected render sees (docs/conventions.md
§11; :mod:`diffenv.fit.prior`). Texels the first probe render (:func:`texel_coverage`'s
sampling) does not reach are unseen (s = 0: they never move).

:func:`backproject` is ``init="targets"``: for a map the images depend on linearly (an
environment seen by mirrors, glass, rough metal or SH-lit diffuse objects), texel i starts at
Σ_p J_pi·y_p / Σ_p J_pi, the targets y averaged over the pixels that see it, weighted by how
much (J = ∂x/∂texel: one render, two AD passes through it): the first step of the
simultaneous iterative reconstruction technique (Gilbert 1972, "Iterative methods for the
three-dimensional reconstruction of an object from projections", J. Theor. Biol. 36). It
puts a sun's energy where the views see it before the first step, instead of hundreds of
log-radiance steps. The render it differentiates looks the map up with nearest filtering
(:data:`BACKPROJECTION_FILTER`): each sample then credits the one texel its direction falls
in, and texel i starts at the mean of those samples' targets (a box kernel, not the bilinear
lookup's tent). The two backward passes are most of the back-projection's cost, and they
are scatter-adds, one per texel and channel a sample reaches: 3 per sample instead of 12.
Where the samples are sparser than the texels, some seen texels get none: such a hole takes
the summed numerators and denominators of its reached 4-neighbours, sweep after sweep
(:data:`HOLE_SWEEPS`; normalized convolution, Knutsson & Westin 1993, "Normalized and
differential convolution", CVPR), so it starts at its neighbourhood's average, not at the
targets' mean (under a sun, a mean far above the sky's radiance). Texels farther than that
from every sample start at the targets' mean.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from .. import _checks
from ..maps import _sampling
from ..render import render
from .params import grid_layout, resolve_parameter

__all__ = ["texel_coverage", "PROBE_PAIRS", "PROBE_SPP", "POINT_CONTRAST", "Probes", "probe",
           "information", "scales_of", "step_scales", "backproject", "BACKPROJECTION_FILTER",
           "HOLE_SWEEPS"]

#: Random-sign vectors per view, each rendered twice (independent samples), that estimate
#: the information F of :func:`step_scales` and the contrast of :func:`probe`.
PROBE_PAIRS = 2
#: Samples per pixel of every probe render but the first (the pairs' products average the
#: samples out); the first samples as :func:`texel_coverage` does and decides the unseen set.
PROBE_SPP = 1
COVERAGE_SPP = 4
#: The texel filter of the render :func:`backproject` differentiates (module docstring).
BACKPROJECTION_FILTER = "nearest"
#: Sweeps of :func:`backproject`'s hole filling: a texel no sample reaches takes its reached
#: 4-neighbours' sums if one lies within this many texels (module docstring).
HOLE_SWEEPS = 4
#: The contrast ratio of a texel whose pixels' footprints are points (bilinear lookups,
#: module docstring): E[(J_i − J_j)²] / E[J_i² + J_j²] = 3/4 for 1-D linear interpolation.
POINT_CONTRAST = 0.75


@dataclass(frozen=True)
class Probes:
    """What :func:`probe` measures per texel (arrays of the data's shape without channels)."""

    information: np.ndarray        # F: mean squared probe gradient (the samples' J)
    expected: np.ndarray           # the same of the expected image (pair products), ≥ 0
    contrast: np.ndarray           # ρ: share of that information left on ± patterns
    unseen: np.ndarray             # the first probe render does not reach the texel


def texel_coverage(scene, name: str = "environment", cameras=None, spp: int = 4,
                   seed: int = 0, threshold: float = 0.0) -> np.ndarray:
    """Boolean mask (the map tensor's shape without channels) of texels that the cameras' renders
    depend on: the texels whose gradient of Σ image (one AD pass per camera, summed over
    channels) exceeds ``threshold`` times the largest one (0: any non-zero gradient).

    Args:
        scene (diffenv.scene.Scene): the scene.
        name (str): parameter name (see :func:`diffenv.fit.params.resolve_parameter`).
        cameras (Sequence[int] | None): camera indices (None: all).
        spp (int): samples per pixel of the probing renders.
        seed (int): their seed.
        threshold (float): relative gradient threshold in [0, 1), e.g. 0.05 for "seen by at
            least 5 % of the pixels that see the most-seen texel".

    Raises:
        ValueError: unknown parameter name, bad spp, seed or threshold.
    """
    owner = "texel_coverage()"
    spp = _checks.count(owner, "spp", spp)
    seed = _checks.seed(owner, seed)
    threshold = _checks.real(owner, "threshold", threshold, minimum=0, maximum=1,
                             open_max=True)
    obj, _ = resolve_parameter(scene, name)
    probe = mi.TensorXf(dr.detach(obj.data))
    dr.enable_grad(probe)
    probing = scene.replace(parameters={name: probe})
    total = mi.Float(0.0)
    for camera in (range(len(scene.cameras)) if cameras is None else cameras):
        # edges=0: the fit's own renders (fit.targets.render_view) take no extra samples
        total = total + dr.sum(render(probing, spp=spp, seed=seed, camera=camera,
                                      edges=0).array)
    dr.backward(total)
    grad = np.abs(np.asarray(dr.grad(probe).numpy(), np.float64).reshape(tuple(probe.shape)))
    if grad.ndim >= 3 and grad.shape[-1] in (1, 3) and len(obj.data.shape) != 2:
        grad = grad.sum(axis=-1)
    return grad > threshold * grad.max() if threshold > 0 else grad > 0


def _weighted_gradients(scene, name: str, views, weightings, seed: int,
                        spp: int = COVERAGE_SPP) -> list[np.ndarray]:
    """∂(Σ_views Σ_p w_p·mask_p·image_p)/∂data at ``scene``'s map for each weighting w in
    ``weightings`` (``w(view, width)``: a flat mi.Float, or 1.0), every view rendered once at
    ``spp`` with ``seed``: the renders and their AD graph are shared, one backward pass per
    weighting (the graph's edges are kept until the last)."""
    from .targets import render_view
    obj, _ = resolve_parameter(scene, name)
    data = mi.TensorXf(dr.detach(obj.data))
    dr.enable_grad(data)
    probing = scene.replace(parameters={name: data})
    images = [render_view(probing, view, spp, seed).array for view in views]
    gradients = []
    for k, weights in enumerate(weightings):
        total = mi.Float(0.0)
        for view, image in zip(views, images):
            weight = weights(view, dr.width(image))
            if view.mask is not None:
                weight = weight * view.mask
            total = total + dr.sum(image * weight)
        last = k == len(weightings) - 1
        dr.backward(total, flags=dr.ADFlag.Default if last else dr.ADFlag.ClearInterior)
        gradients.append(np.asarray(dr.grad(data).numpy(), np.float64).reshape(
            tuple(data.shape)))
        dr.clear_grad(data)
    return gradients


def _weighted_gradient(scene, name: str, views, weights, seed: int,
                       spp: int = COVERAGE_SPP) -> np.ndarray:
    """The gradient of :func:`_weighted_gradients` for the one weighting ``weights``."""
    return _weighted_gradients(scene, name, views, (weights,), seed, spp)[0]


def _sign_pair(scene, name: str, views, pair: int) -> tuple[np.ndarray, np.ndarray]:
    """The gradients of Σ r·mask·image for one random-sign vector r per view, from two
    renders of independent samples (seeds 2·pair and 2·pair + 1), shaped like the data; the
    very first at :func:`texel_coverage`'s sampling (spp 4, seed 0), the rest at PROBE_SPP."""
    rng = np.random.default_rng([pair, 0x5EED])
    signs = {}

    def weights(view, width):
        if id(view) not in signs:
            signs[id(view)] = mi.Float(rng.integers(0, 2, size=width).astype(np.float32) * 2 - 1)
        return signs[id(view)]
    return tuple(_weighted_gradient(scene, name, views, weights, 2 * pair + k,
                                    COVERAGE_SPP if pair == k == 0 else PROBE_SPP)
                 for k in (0, 1))


def _texels(values: np.ndarray, shape: tuple) -> np.ndarray:
    """``values`` of a data ``shape`` as [texels, channels]."""
    channels = 1 if len(shape) == 2 else shape[-1]
    return values.reshape(-1, channels)


def probe(scene, name: str, views) -> Probes:
    """The :class:`Probes` of ``scene``'s map ``name`` for the fit's ``views``
    (:class:`diffenv.fit.targets.View`; module docstring)."""
    from .prior import texel_neighbours
    obj, _ = resolve_parameter(scene, name)
    shape = tuple(obj.data.shape)
    spatial, _ = grid_layout(shape)
    index, valid = texel_neighbours(obj, spatial)
    squares, product, contrast, total, unseen = 0.0, 0.0, 0.0, 0.0, None
    for pair in range(PROBE_PAIRS):
        first, second = (_texels(g, shape) for g in _sign_pair(scene, name, views, pair))
        squares = squares + (np.square(first) + np.square(second)).sum(axis=-1)
        diagonal = (first * second).sum(axis=-1)
        product = product + diagonal
        for k in range(4):
            j = index[k]
            contrast = contrast + valid[k] * ((first - first[j]) * (second - second[j])).sum(-1)
            total = total + valid[k] * (diagonal + diagonal[j])
        if unseen is None:
            unseen = np.all(first == 0, axis=-1)
    texel_shape = shape if len(shape) == 2 else shape[:-1]
    # Noisy per texel (a few pixels see it): both sums are averaged over the texel and its
    # neighbours before the ratio, as the prior smooths the information.
    near = np.concatenate([np.arange(index.shape[1])[None], index])
    weight = np.concatenate([np.ones((1, index.shape[1]), bool), valid])
    contrast = (contrast[near] * weight).sum(axis=0)
    total = (total[near] * weight).sum(axis=0)
    # No information of the expected image above the probes' noise: nothing resolved.
    ratio = np.where(total > 0, np.clip(contrast / np.where(total > 0, total, 1), 0, None), 0.0)
    return Probes((squares / (2 * PROBE_PAIRS)).reshape(texel_shape),
                  np.maximum(product / PROBE_PAIRS, 0).reshape(texel_shape),
                  ratio.reshape(texel_shape), unseen.reshape(texel_shape))


def backproject(scene, name: str, views, spp: int = COVERAGE_SPP,
                filter: str = BACKPROJECTION_FILTER) -> np.ndarray:
    """The back-projected targets (module docstring) for the environment ``name`` of
    ``scene``, shaped like its data; texels that no sample reaches take their reached
    neighbours' average (:data:`HOLE_SWEEPS`), and those farther from every sample the mean
    of the targets. Both passes use the same ``spp`` samples (seed 0), so the ratio weighs
    each texel's pixels consistently at any spp; :func:`diffenv.fit.fit` samples them as its
    iterations do. ``filter`` is the lookup of the differentiated render ("nearest" or
    "linear": the map's own J).

    Raises:
        ValueError: ``name`` is not an environment map, or an unknown filter.
    """
    filter = _sampling.check_filter("backproject()", filter)
    obj, kind = resolve_parameter(scene, name)
    if kind != "environment":
        raise ValueError(f"backproject(): parameter {name!r} is a {kind} map; only an "
                         f"environment is back-projected")
    looked_up = copy.copy(obj)       # the caller's map is not touched
    looked_up.filter = filter
    ones, weighted = _weighted_gradients(scene.replace(environment=looked_up), name, views, (
        lambda view, width: 1.0, lambda view, width: view.target), 0, spp)
    ones, weighted = _filled(obj, ones, weighted)
    seen = ones > 0
    fallback = float(dr.mean(dr.concat([view.target for view in views]))[0])
    return np.where(seen, weighted / np.where(seen, ones, 1.0), fallback)


def _filled(map_obj, ones: np.ndarray, weighted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`backproject`'s two sums (data-shaped) with the holes filled: up to
    :data:`HOLE_SWEEPS` Jacobi sweeps in which every texel with no weight in any channel takes
    the sums of its 4-neighbours that have some (module docstring)."""
    from .prior import texel_neighbours
    shape = ones.shape
    ones, weighted = _texels(ones, shape).copy(), _texels(weighted, shape).copy()
    index = valid = None
    for _ in range(HOLE_SWEEPS):
        holes = np.flatnonzero(~np.any(ones > 0, axis=-1))
        if holes.size == 0:
            break
        if index is None:
            index, valid = texel_neighbours(map_obj, grid_layout(shape)[0])
        near, exists = index[:, holes], valid[:, holes, None]
        sums = [(values[near] * exists).sum(axis=0) for values in (ones, weighted)]
        reached = np.any(sums[0] > 0, axis=-1)
        if not reached.any():
            break
        ones[holes[reached]], weighted[holes[reached]] = (v[reached] for v in sums)
    return ones.reshape(shape), weighted.reshape(shape)


def information(scene, name: str, views) -> tuple[np.ndarray, np.ndarray]:
    """The information F of every texel of ``scene``'s map ``name`` (module docstring: the
    Hutchinson estimate of the Gauss–Newton diagonal) for the fit's ``views``
    (:class:`diffenv.fit.targets.View`), and the mask of unseen texels (those the first probe
    render does not reach); both shaped like the map's data without its channel axis."""
    probes = probe(scene, name, views)
    return probes.information, probes.unseen


def scales_of(information: np.ndarray, unseen: np.ndarray, floor: float) -> np.ndarray:
    """The step scales s of :func:`step_scales` from :func:`information`'s results."""
    root = np.sqrt(information)
    seen = root[~unseen]
    if seen.size == 0:
        return np.zeros(root.shape)
    reference = floor * float(np.median(seen))
    scale = np.ones(root.shape) if reference <= 0 else np.minimum(1.0, root / reference)
    return np.where(unseen, 0.0, scale)


def step_scales(scene, name: str, views, floor: float) -> tuple[np.ndarray, np.ndarray]:
    """The step scale s of every texel of ``scene``'s map ``name`` (module docstring) for the
    fit's ``views`` (:class:`diffenv.fit.targets.View`), and the mask of unseen texels.

    Returns:
        tuple: (s, unseen), both shaped like the map's data without its channel axis; s is
        in [0, 1], 0 exactly where ``unseen``.
    """
    info, unseen = information(scene, name, views)
    return scales_of(info, unseen, floor), unseen
