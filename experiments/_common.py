"""What the fit experiments share: where results go, the sphere scenes, scoring and writers.

``fit_envmap``, ``fit_bump`` and ``prefiltered`` import from here (no experiment imports
another). :class:`ErrorTracker` is a :func:`diffenv.fit.fit` callback that scores the fitted
map every few iterations against wall time with its own scoring time taken out; the writers
write atomically (:mod:`diffenv.io`).
"""

from __future__ import annotations

import math
import os
import shlex
import time
from pathlib import Path
from typing import Callable

import drjit as dr
import mitsuba as mi
import numpy as np

from diffenv.io import atomic_write, write_figure
from diffenv.scene import Camera, Material, Scene, SceneObject

__all__ = ["RESULTS", "CAMERA_ORIGINS", "sphere_scene", "psnr", "ErrorTracker", "save_plot",
           "write_text", "provenance", "reset_peak_rss", "peak_rss_mib", "best_drop", "save_curves",
           "rim_mask"]

RESULTS = Path(__file__).resolve().parent / "results"
#: Camera positions (distance 4 from the unit sphere at the origin), in the order views are
#: added: ±z, ±x, ±y (the ±y ones slightly off the axis, so the up vector is defined), then
#: the eight cube-corner directions (alternating hemispheres, so any count is balanced).
_CORNER = 4 / math.sqrt(3)
CAMERA_ORIGINS = ((0, 0, 4), (4, 0, 0), (0, 0, -4), (-4, 0, 0), (0, 4, 0.001), (0, -4, 0.001)) \
    + tuple((sx * _CORNER, sy * _CORNER, sz * _CORNER)
            for sx, sy, sz in ((1, 1, 1), (-1, -1, -1), (-1, 1, 1), (1, -1, -1),
                               (1, 1, -1), (-1, -1, 1), (-1, 1, -1), (1, -1, 1)))


def sphere_scene(material: Material, environment, views: int, size: int,
                 envmap_height: int) -> Scene:
    """A unit sphere of ``material`` under ``environment``, seen from the first ``views``
    :data:`CAMERA_ORIGINS` (fov 40°, ``size``² pixels); the reference renders the
    environment as a lat-long map of ``envmap_height`` rows."""
    cameras = [Camera(origin=o, fov=40.0, width=size, height=size)
               for o in CAMERA_ORIGINS[:views]]
    scene = Scene(cameras, [SceneObject("sphere", material)], environment=environment)
    scene.reference.envmap_height = envmap_height
    return scene


def rim_mask(camera: Camera, max_angle: float) -> np.ndarray:
    """``[H, W]`` float mask of a :func:`sphere_scene` camera: 0 where the pixel centre's ray
    hits the unit sphere with its normal more than ``max_angle`` degrees from the ray (the
    rim), 1 elsewhere (the middle of the sphere and the background).

    The sphere sits on the view axis, so the mask is radially symmetric: a ray at angle ψ from
    the axis, from distance D, meets the sphere at the normal angle γ with sin γ = D·sin ψ.
    Near the rim a pixel's footprint covers tens of degrees of the environment (a mirror
    sphere's reflection angle 2γ changes by 2/cos γ per unit of image radius), so those
    pixels mix a sun into far-away sky texels (Debevec 1998, "Rendering synthetic objects into
    real scenes", §3: light probes are unreliable at the rim)."""
    distance = float(np.linalg.norm(camera.origin))
    half = math.tan(math.radians(camera.fov) / 2)
    y, x = (np.mgrid[0:camera.height, 0:camera.width] + 0.5)
    x = (2 * x / camera.width - 1) * half
    y = (2 * y / camera.height - 1) * half * camera.height / camera.width
    sin_psi = np.sqrt(x * x + y * y) / np.sqrt(1 + x * x + y * y)
    impact = distance * sin_psi
    keep = (impact > 1) | (impact <= math.sin(math.radians(max_angle)))
    return keep.astype(np.float32)


def psnr(fitted: np.ndarray, truth: np.ndarray, seen: np.ndarray) -> float:
    """PSNR (dB) over the seen texels, peak = the truth's maximum there."""
    error = (fitted - truth)[seen]
    mse = float(np.mean(np.square(error)))
    peak = float(truth[seen].max())
    return 10 * math.log10(peak * peak / mse) if mse > 0 else math.inf


class ErrorTracker:
    """A fit callback recording rows (iteration, wall time without its own cost, *scores).

    Args:
        name (str): the fitted parameter to score.
        shape (tuple): the shape ``score`` receives the map in.
        every (int): score at the start (iteration 0, :class:`diffenv.fit.Progress`), at
            iteration 1 and every ``every`` iterations.
        score (callable): fitted map (numpy, ``shape``) -> tuple of numbers.
    """

    def __init__(self, name: str, shape: tuple, every: int,
                 score: Callable[[np.ndarray], tuple]):
        self.name, self.shape, self.every, self.score = name, tuple(shape), every, score
        self.rows, self.own_time = [], 0.0

    @classmethod
    def psnr(cls, name: str, truth: np.ndarray, seen: np.ndarray, every: int) -> ErrorTracker:
        """Rows (iteration, wall time, PSNR over the ``seen`` texels of ``truth``)."""
        return cls(name, truth.shape, every, lambda value: (psnr(value, truth, seen),))

    def __call__(self, progress):
        if progress.iteration % self.every and progress.iteration != 1:
            return
        # The fit's clock stopped when this iteration was *submitted*; its kernels may still
        # be running. Wait for them and count that wait as fit time; only the scoring below
        # is the tracker's own time, taken out of every later row.
        wait_start = time.perf_counter()
        dr.sync_thread()
        start = time.perf_counter()
        done = progress.elapsed + (start - wait_start) - self.own_time
        value = np.asarray(progress.params[self.name].numpy()).reshape(self.shape)
        scores = tuple(self.score(value))
        self.own_time += time.perf_counter() - start
        self.rows.append((progress.iteration, done) + scores)


def row_at(rows, iteration: int):
    """The tracker row of ``iteration`` (the first row at or after it)."""
    return next((row for row in rows if row[0] >= iteration), rows[-1])


def reset_peak_rss() -> None:
    """Reset the process's peak resident set size (Linux: writing 5 to /proc/self/clear_refs
    resets VmHWM, proc(5)), so :func:`peak_rss_mib` then gives the peak of what follows."""
    try:
        with open("/proc/self/clear_refs", "w") as stream:
            stream.write("5")
    except OSError:
        pass


def peak_rss_mib() -> float:
    """Peak resident set size (MiB) since the last :func:`reset_peak_rss` (VmHWM)."""
    try:
        with open("/proc/self/status") as stream:
            for line in stream:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def best_drop(rows, column: int = 2, higher_is_better: bool = True) -> float:
    """How far the score in ``column`` of tracker rows falls after its best row (≥ 0): the
    best value minus the worst one at or after it, in the score's units."""
    values = np.array([r[column] for r in rows], dtype=np.float64)
    if not higher_is_better:
        values = -values
    best = int(np.argmax(values))
    return float(values[best] - values[best:].min())


def save_plot(path, draw) -> None:
    """A figure of two side-by-side axes drawn by ``draw(axes)``, written to ``path``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    draw(axes)
    for axis in axes:
        axis.grid(True, alpha=0.3)
    write_figure(path, fig, dpi=100)


def save_curves(path, curves: dict, left: tuple[int, str], right: tuple[int, str]) -> None:
    """Two panels of score curves against wall time: ``curves`` maps a label to tracker rows
    (iteration, wall time, *scores); ``left``/``right`` are (row column, axis label)."""
    def draw(axes):
        for label, rows in curves.items():
            rows = np.array(rows)
            for axis, (column, _) in zip(axes, (left, right)):
                axis.plot(rows[:, 1], rows[:, column], label=label)
        for axis, (_, name) in zip(axes, (left, right)):
            axis.set_xlabel("wall time (s)")
            axis.set_ylabel(name)
        axes[0].legend(fontsize=6)
    save_plot(path, draw)


def write_text(path, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_write(path) as stream:
        stream.write(text)


#: fit() settings of plain Adam, as Mitsuba's prb runs it: one level, a constant learning
#: rate, no coverage scaling or prior, the last iterate reported (the studies' "former
#: defaults" and "prb's settings").
PLAIN_ADAM = dict(levels=1, schedule="constant", coverage_floor=None, coverage_prior=None,
                  average=None)


def provenance(script: str, argv) -> str:
    """The first lines of a results file: the command that made it (shell-quoted: a
    configuration name with spaces is one argument) and the libraries used."""
    load = ", ".join(f"{value:.1f}" for value in os.getloadavg())
    return (f"Command: `{shlex.join(['python', '-m', f'experiments.{script}', *argv])}`  \n"
            f"Variant {mi.variant()}, Mitsuba {mi.__version__}, Dr.Jit {dr.__version__}, "
            f"{os.cpu_count()} CPU threads visible; load average at the start {load} (the "
            f"machine is shared: wall times vary with it).\n\n")
