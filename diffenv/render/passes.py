"""Renders of any size and spp: the wavefront split into passes of at most ``max_lanes`` lanes.

A Dr.Jit array holds fewer than 2³² entries, and a wavefront's memory grows with its lanes, so
:func:`render_passes` cuts the ``width · height · spp`` lanes of a render into passes
(:func:`plan_passes`) and reduces each to per-pixel sums:

* ``spp ≤ max_lanes``: each pass is a range of whole pixels with all their samples. A lane's
  pixel and sample indices, hence its random numbers (TEA of (pixel · spp + sample, seed),
  :mod:`.camera`), and each pixel's block reduction are the same as in one wavefront, so the
  image is *bitwise* the one-pass image, whatever the budget.
* ``spp > max_lanes``: a pass is a range of pixels with a range of their samples (sample
  indices stay global, so the samples are still the one stratified set of ``spp``); each
  pass's per-pixel sums are accumulated in float64 and divided by ``spp`` at the end. The image
  depends on the budget only through float rounding.

The same seed gives the same image (every pass is deterministic). With ``to_numpy`` each pixel
range is read back to a host array as it completes (for images of more than 2³² values; not
differentiable); otherwise the ranges are concatenated on the device and gradients reach the
maps through every pass.
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from .camera import Lanes

__all__ = ["MAX_LANES", "LANE_LIMIT", "Pass", "plan_passes", "render_passes"]

#: Default lanes per pass: 2²⁴ (16.8 M). The evaluated per-lane colours take 12 bytes each, a
#: few hundred MB per pass, on either backend; 256² at 256 spp is still one pass.
MAX_LANES = 1 << 24
#: Dr.Jit's largest array (entries), and so the largest lane and pixel index.
LANE_LIMIT = (1 << 32) - 1


@dataclass(frozen=True)
class Pass:
    """Pixels ``[first_pixel, first_pixel + pixels)``, samples ``[first_sample, first_sample +
    samples)`` of each."""

    first_pixel: int
    pixels: int
    first_sample: int
    samples: int


def plan_passes(pixels: int, spp: int, max_lanes: int = MAX_LANES) -> list[Pass]:
    """The passes of a ``pixels × spp`` render, each of at most ``max_lanes`` lanes, pixel
    ranges outermost (module docstring)."""
    if spp <= max_lanes:
        chunk, per_pass = spp, max_lanes // spp
    else:
        chunk = max(1, max_lanes // pixels)
        per_pass = max(1, min(pixels, max_lanes // chunk))
    return [Pass(p, min(per_pass, pixels - p), s, min(chunk, spp - s))
            for p in range(0, pixels, per_pass) for s in range(0, spp, chunk)]


def _lanes(part: Pass, width: int, height: int, spp: int, seed, pixels=None) -> Lanes:
    """The lanes of ``part``; with ``pixels`` (a ``mi.UInt32`` of film pixel indices) the
    pass's pixel ranges index that list instead of the film."""
    lane = dr.arange(mi.UInt32, part.pixels * part.samples)
    if pixels is None and part.pixels == width * height and part.samples == spp:
        pixel = lane // spp                                          # the whole render
        return Lanes(pixel, lane - pixel * spp, width, height, spp, seed)
    # The first pixel and sample are opaque: every full pass replays one compiled kernel.
    local = lane // part.samples
    sample = lane - local * part.samples + dr.opaque(mi.UInt32, part.first_sample)
    pixel = local + dr.opaque(mi.UInt32, part.first_pixel)
    if pixels is not None:
        pixel = dr.gather(mi.UInt32, pixels, pixel)
    return Lanes(pixel, sample, width, height, spp, seed)


def pixel_sums(color: mi.Color3f, pixels: int, samples: int) -> mi.Color3f:
    """Per-pixel sums of ``samples`` consecutive lanes of ``color`` (``pixels`` of them)."""
    if dr.width(color) != pixels * samples:
        # nothing per-lane touched the colour (no objects and no environment): a black literal
        color = color + dr.zeros(mi.Color3f, pixels * samples)
    if samples == 1:
        return color
    # Channel-major flattening (order="C": all red lanes, then green, then blue) is a scatter
    # inside the shading kernel, so the kernel runs once; each channel's lanes then form
    # contiguous blocks of `samples` per pixel, and one block reduction sums all three.
    planar = dr.ravel(color, order="C")
    dr.eval(planar)
    return dr.unravel(mi.Color3f, dr.block_reduce(dr.ReduceOp.Add, planar, samples,
                                                  mode="evaluated"), order="C")


def _ranges(radiance, plan: list[Pass], lanes_of, spp: int, bar):
    """Yield (first pixel, mean Color3f) of every pixel range of ``plan``, whose lanes
    ``lanes_of(part)`` builds."""
    index = 0
    while index < len(plan):
        first, total = plan[index], None
        while index < len(plan) and plan[index].first_pixel == first.first_pixel:
            part = plan[index]
            sums = pixel_sums(radiance(lanes_of(part)), part.pixels, part.samples)
            if part.samples == spp:
                total = sums * (1.0 / spp)      # as the one-pass box filter computes it
            else:                                # a sample range: accumulate in float64
                wide = dr.float64_array_t(mi.Color3f)(sums)
                total = wide if total is None else total + wide
                dr.eval(total)
            if bar is not None:
                bar.update(part.pixels * part.samples)
            index += 1
        if first.samples != spp:
            total = mi.Color3f(total * (1.0 / spp))
        yield first.first_pixel, total


def render_passes(radiance, width: int, height: int, spp: int, seed: int,
                  max_lanes: int | None = None, progress: bool = False,
                  to_numpy: bool = False, edges: mi.UInt32 | None = None,
                  edge_samples: int = 0):
    """The box-filtered image of ``radiance(lanes) -> mi.Color3f`` (one colour per lane).

    Args:
        radiance: shades the :class:`~diffenv.render.camera.Lanes` of one pass.
        width, height, spp, seed: the render's film, samples per pixel and seed.
        max_lanes (int | None): lanes per pass (default :data:`MAX_LANES`).
        progress (bool): a tqdm bar (stderr) when there are several passes.
        to_numpy (bool): assemble a float32 numpy array on the host (module docstring).
        edges (mi.UInt32 | None): film pixels that take ``edge_samples · spp`` more samples
            (:mod:`.edges`: silhouette pixels), their value the mean of all their samples.
        edge_samples (int): extra samples per spp of each pixel of ``edges`` (0: none).

    Returns:
        mi.TensorXf | numpy.ndarray: [height, width, 3].
    """
    pixels = width * height
    max_lanes = MAX_LANES if max_lanes is None else max_lanes
    plan = plan_passes(pixels, spp, max_lanes)
    extra = edge_samples * spp if edges is not None and dr.width(edges) else 0
    edge_plan = plan_passes(dr.width(edges), extra, max_lanes) if extra else []
    bar = None
    if progress and len(plan) + len(edge_plan) > 1:
        from tqdm.auto import tqdm
        bar = tqdm(total=pixels * spp + (dr.width(edges) * extra if extra else 0),
                   desc="render", unit="lane", unit_scale=True, dynamic_ncols=True)
    try:
        ranges = _ranges(radiance, plan, lambda part: _lanes(part, width, height, spp, seed),
                         spp, bar)
        extra_mean = None
        if extra:
            from .edges import extra_seed
            seeded = extra_seed(seed)
            parts = [color for _, color in _ranges(
                radiance, edge_plan,
                lambda part: _lanes(part, width, height, extra, seeded, edges), extra, bar)]
            extra_mean = parts[0] if len(parts) == 1 else mi.Color3f(
                *(dr.concat([c[k] for c in parts]) for k in range(3)))
        share = extra / (spp + extra) if extra else 0.0    # the extra samples' weight
        if to_numpy:
            image = np.empty((pixels, 3), np.float32)
            for first, color in ranges:
                image[first:first + dr.width(color)] = np.asarray(dr.ravel(color)).reshape(-1, 3)
            if extra:
                where = np.asarray(edges).astype(np.int64)
                mean = np.asarray(dr.ravel(extra_mean)).reshape(-1, 3)
                image[where] += np.float32(share) * (mean - image[where])
            return image.reshape(height, width, 3)
        parts = [dr.ravel(color) for _, color in ranges]
        flat = parts[0] if len(parts) == 1 else dr.concat(parts)
        if extra:
            flat = _mixed_in(flat, edges, extra_mean, share)
        return mi.TensorXf(flat, shape=(height, width, 3))
    finally:
        if bar is not None:
            bar.close()


def _mixed_in(flat: mi.Float, edges: mi.UInt32, extra_mean: mi.Color3f, share: float
              ) -> mi.Float:
    """``flat`` (interleaved RGB per pixel) with each pixel of ``edges`` moved to
    (1 − share)·its value + share·``extra_mean`` (the mean of all its samples, weighted by
    their counts); differentiable in both."""
    added = dr.zeros(mi.Float, dr.width(flat))
    for channel in range(3):
        index = edges * 3 + channel
        dr.scatter_add(added, share * (extra_mean[channel] - dr.gather(mi.Float, flat, index)),
                       index)
    return flat + added
