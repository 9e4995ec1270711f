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

Silhouette pixels' extra sets of samples (:class:`ExtraSamples`, :mod:`.edges`) are *virtual
pixels* after the film's, planned and shaded as further passes of the same kernel, then
averaged into their film pixels.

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

__all__ = ["MAX_LANES", "LANE_LIMIT", "Pass", "plan_passes", "render_passes", "ExtraSamples"]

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


def _lanes(part: Pass, width: int, height: int, spp: int, seed, tables=None) -> Lanes:
    """The lanes of ``part``; with ``tables`` (:class:`ExtraSamples`) the pass's pixel
    ranges index its virtual pixels (a film pixel and a sequence key each)."""
    lane = dr.arange(mi.UInt32, part.pixels * part.samples)
    if tables is None and part.pixels == width * height and part.samples == spp:
        pixel = lane // spp                                          # the whole render
        return Lanes(pixel, lane - pixel * spp, width, height, spp, seed)
    # The first pixel and sample are opaque: every full pass replays one compiled kernel.
    local = lane // part.samples
    sample = lane - local * part.samples + dr.opaque(mi.UInt32, part.first_sample)
    pixel = local + dr.opaque(mi.UInt32, part.first_pixel)
    if tables is None:
        return Lanes(pixel, sample, width, height, spp, seed)
    return Lanes(dr.gather(mi.UInt32, tables.pixel, pixel), sample, width, height, spp, seed,
                 key=pixel)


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


def _ranges(radiance, plan: list[Pass], lanes_of, spp: int, bar, separate: bool = False):
    """Yield (first pixel, mean Color3f) of every pixel range of ``plan``, whose lanes
    ``lanes_of(part)`` builds; ``separate``: each pass's colours evaluated by themselves."""
    index = 0
    while index < len(plan):
        first, total = plan[index], None
        while index < len(plan) and plan[index].first_pixel == first.first_pixel:
            part = plan[index]
            color = radiance(lanes_of(part))
            if separate:
                # the shading kernel's own outputs, not the flattening's scatter (whose
                # offsets are literals of the pass's width): then every pass, the extra
                # samples' included, is the same kernel, compiled once
                dr.eval(color)
            sums = pixel_sums(color, part.pixels, part.samples)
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


class ExtraSamples:
    """The *virtual pixels* of a render whose film pixels ``edges`` take ``sets`` more sets
    of spp samples (:mod:`.edges`): the film's pixels 0 … P − 1, then set j of edge pixel e
    at P + e·sets + j. Every virtual pixel's samples are one scrambled sequence keyed by its
    own index (a film pixel's key is its index, as without extra samples). The film's and
    the extra sets' lanes are separate passes of one traced kernel (opaque offsets): a
    second launch, not a second compilation.

    Attributes:
        pixel (mi.UInt32): the film pixel of each virtual pixel.
        edges (mi.UInt32): the film pixels with extra sets; sets (int): sets each.
        pixels (int): the film's pixels.
    """

    _diffenv_stable = True          # built once per (silhouette pixels, sets), never changed

    def __init__(self, edges: np.ndarray, pixels: int, sets: int):
        edges = np.asarray(edges, np.uint32)
        self.sets, self.pixels, self.count = int(sets), int(pixels), int(edges.size)
        self.pixel = mi.UInt32(np.concatenate([np.arange(pixels, dtype=np.uint32),
                                               np.repeat(edges, sets)]))
        self.edges = mi.UInt32(edges)


def render_passes(radiance, width: int, height: int, spp: int, seed: int,
                  max_lanes: int | None = None, progress: bool = False,
                  to_numpy: bool = False, extra: ExtraSamples | None = None):
    """The box-filtered image of ``radiance(lanes) -> mi.Color3f`` (one colour per lane).

    Args:
        radiance: shades the :class:`~diffenv.render.camera.Lanes` of one pass.
        width, height, spp, seed: the render's film, samples per pixel and seed.
        max_lanes (int | None): lanes per pass (default :data:`MAX_LANES`).
        progress (bool): a tqdm bar (stderr) when there are several passes.
        to_numpy (bool): assemble a float32 numpy array on the host (module docstring).
        extra (ExtraSamples | None): film pixels that take more sets of spp samples, their
            value the mean of all their samples (:mod:`.edges`).

    Returns:
        mi.TensorXf | numpy.ndarray: [height, width, 3].
    """
    pixels = width * height
    if extra is not None and not extra.count:
        extra = None
    budget = MAX_LANES if max_lanes is None else max_lanes
    plan = plan_passes(pixels, spp, budget)
    extra_plan = [] if extra is None else [
        Pass(p.first_pixel + pixels, p.pixels, p.first_sample, p.samples)
        for p in plan_passes(extra.count * extra.sets, spp, budget)]
    bar = None
    if progress and len(plan) + len(extra_plan) > 1:
        from tqdm.auto import tqdm
        bar = tqdm(total=(pixels + (extra.count * extra.sets if extra else 0)) * spp,
                   desc="render", unit="lane", unit_scale=True, dynamic_ncols=True)

    def lanes_of(part: Pass) -> Lanes:
        return _lanes(part, width, height, spp, seed, extra)
    try:
        separate = extra is not None
        ranges = _ranges(radiance, plan, lanes_of, spp, bar, separate)
        sets = None if extra is None else [color for _, color in _ranges(
            radiance, extra_plan, lanes_of, spp, bar, separate)]
        if to_numpy:
            image = np.empty((pixels, 3), np.float32)
            for first, color in ranges:
                image[first:first + dr.width(color)] = np.asarray(dr.ravel(color)).reshape(-1, 3)
            if extra is not None:
                _mix_on_host(image, np.concatenate(
                    [np.asarray(dr.ravel(c)).reshape(-1, 3) for c in sets]), extra)
            return image.reshape(height, width, 3)
        flat = _joined([color for _, color in ranges])
        if extra is not None:
            flat = _mixed(flat, _joined(sets), extra)
        return mi.TensorXf(flat, shape=(height, width, 3))
    finally:
        if bar is not None:
            bar.close()


def _joined(colors: list) -> mi.Float:
    """The interleaved RGB of consecutive pixel ranges' colours, as one array."""
    parts = [dr.ravel(color) for color in colors]
    return parts[0] if len(parts) == 1 else dr.concat(parts)


def _mixed(flat: mi.Float, sets: mi.Float, extra: ExtraSamples) -> mi.Float:
    """``flat`` (the film's interleaved RGB means) with each pixel of ``extra.edges`` moved
    to the mean of its own and its extra sets' means (``sets``, interleaved, edge-major:
    equal sample counts, equal weights); differentiable in both."""
    added = dr.zeros(mi.Float, dr.width(flat))
    # one lane per edge pixel and channel (not a loop over channels: a third of the code to
    # compile on a first render)
    lane = dr.arange(mi.UInt32, 3 * extra.count)
    edge = lane // 3
    channel = lane - edge * 3
    index = dr.gather(mi.UInt32, extra.edges, edge) * 3 + channel
    own = dr.gather(mi.Float, flat, index)
    total = own
    for j in range(extra.sets):     # a new array each time: += would change own too
        total = total + dr.gather(mi.Float, sets, (edge * extra.sets + j) * 3 + channel)
    dr.scatter_add(added, total * (1.0 / (1 + extra.sets)) - own, index)
    return flat + added


def _mix_on_host(image: np.ndarray, sets: np.ndarray, extra: ExtraSamples) -> None:
    """:func:`_mixed` in place on host arrays ([P, 3] and [count · sets, 3]), in float32 and
    in the device's order of operations: the same bits."""
    edges = np.asarray(extra.edges).astype(np.int64)
    own = image[edges]
    total = own.copy()
    for j in range(extra.sets):
        total += sets[j::extra.sets]
    image[edges] = own + (total * np.float32(1.0 / (1 + extra.sets)) - own)
