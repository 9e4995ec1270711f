"""The differentiable forward model: ``render(scene) -> mi.TensorXf[H, W, 3]`` (linear radiance).

One wavefront of ``width · height · spp`` lanes (:mod:`.camera`): primary rays, visibility in
closed form or with Mitsuba (:mod:`.intersect`), specular bounces (:mod:`.transport`),
diffenv's shading (:mod:`.shade`, lights in :mod:`.lights`), then one block reduction over
each pixel's ``spp`` consecutive lanes (a box filter); silhouette and light-boundary pixels
may take more samples (:mod:`.edges`). A render of more lanes than ``max_lanes`` runs in passes
(:mod:`.passes`; any size and spp, the same image for the same seed). Gradients flow to
whatever map tensors the caller grad-enabled (environment texels, height texels) and to
nothing else.
"""

from __future__ import annotations

import mitsuba as mi

from .. import _checks
from ..scene import ESTIMATORS, Scene
from ..shading.envlight import clear_lighting_cache
from .camera import Lanes, camera_rays, primary_rays, sample_offsets
from .edges import edge_samples_for, extra_samples, light_boundary_direction
from .frozen import RECORDINGS, Described, fingerprint, frozen_render
from .intersect import INTERSECTORS, analytic_shape, uses_closed_form
from .lights import light_rotation
from .passes import LANE_LIMIT, MAX_LANES, render_passes
from .sampled import SHADERS as SAMPLED_SHADERS
from .sampled import prepare_sampled_lighting
from .shade import SHADERS, prepare_lighting
from .transport import needs_bounce_loop, path_radiance

#: Scenes already validated: their fingerprint -> whether they intersect in closed form.
_CHECKED: dict = {}

__all__ = ["render", "primary_rays", "sample_offsets", "light_rotation", "analytic_shape",
           "uses_closed_form", "clear_lighting_cache", "needs_bounce_loop", "INTERSECTORS"]


def render(scene: Scene, spp: int = 1, seed: int = 0, camera: int = 0,
           light_angle: float | None = None, jitter: bool = True,
           intersector: str = "auto", max_lanes: int | None = None, progress: bool = False,
           to_numpy: bool = False, bounces: int | None = None,
           estimator: str | None = None, freeze: bool = True,
           edges: int | None = None) -> mi.TensorXf:
    """Render one camera of a scene: linear radiance, ``mi.TensorXf`` of shape [H, W, 3].

    Args:
        scene (Scene): what to render; its ``environment`` and objects' ``bump`` are read now.
        spp (int): samples per pixel (>= 1), stratified, box filter.
        seed (int): seed of the sample pattern (same seed, same image).
        camera (int): index into ``scene.cameras``.
        light_angle (float | None): rotate every light about the world +y axis by this many
            degrees (right-handed: +x turns toward −z), e.g. to animate ``bump_quad``.
        jitter (bool): False puts samples at their strata's centres (deterministic rays, for
            tests); True (default) jitters them.
        intersector (str): ``"auto"`` (closed form when every object is analytic, else
            Mitsuba's ``ray_intersect``), ``"mitsuba"`` or ``"analytic"`` (:mod:`.intersect`).
        max_lanes (int | None): lanes (pixels × samples) per pass (default
            ``passes.MAX_LANES``); more run in passes (:mod:`.passes`), any spp and size.
        progress (bool): a progress bar (stderr) when the render takes several passes.
        to_numpy (bool): return a float32 numpy array assembled on the host pass by pass (not
            differentiable; for images of more than 2**32 values, beyond a Dr.Jit array).
        bounces (int | None): the most surface hits of a path before it reads the
            environment (>= 1; None: ``scene.bounces``); 1 is classic environment mapping
            (:mod:`.transport`).
        estimator (str | None): ``"unbiased"`` or ``"prefiltered"`` shading of rough mirrors
            and environment-lit diffuse objects (None: ``scene.estimator``; :mod:`.sampled`).
        freeze (bool): replay recorded kernels for a plan rendered before (:mod:`.frozen`);
            False traces every call (inputs rebuilt every call gain nothing from a recording).
        edges (int | None): extra sets of spp samples in silhouette pixels (:mod:`.edges`:
            pixels whose footprint spans two surfaces or a surface and the background) and,
            under a sun, light-boundary pixels (bump-mapped facets the sun lights and facets
            it does not), found before any sample is drawn, so still unbiased; None: by the
            objects' materials and whether the environment has a bright set, with the
            unbiased estimator and ``jitter`` (``edges.material_edge_samples``), else 0.

    Returns:
        mi.TensorXf: [height, width, 3] (numpy.ndarray with ``to_numpy``). Differentiable with
        respect to every grad-enabled map tensor (environment texels, height/normal map texels).

    Raises:
        TypeError, ValueError, diffenv.SceneError: bad scene (see ``Scene.validate``), spp,
            seed, camera index, light_angle, intersector or edges (the message says which).
    """
    # ---- validate (a scene seen before, unchanged, was checked already) ----------------
    if not isinstance(scene, Scene):
        raise TypeError(f"render(): scene must be a diffenv.Scene, got {type(scene).__name__}")
    scene_arrays: list = []
    described = fingerprint((scene, scene.reference, intersector), scene_arrays)
    closed_form = _CHECKED.get(described)
    if closed_form is None:
        scene.validate("render()")
        closed_form = uses_closed_form(scene.objects, intersector)
        _CHECKED[described] = closed_form
        while len(_CHECKED) > 4 * RECORDINGS:
            _CHECKED.pop(next(iter(_CHECKED)))
    spp = _checks.count("render()", "spp", spp)
    seed = _checks.seed("render()", seed)
    view = scene.camera(camera)
    rotation = light_rotation(light_angle)
    max_lanes = MAX_LANES if max_lanes is None else _checks.count("render()", "max_lanes",
                                                                   max_lanes)
    _check_extent(view, spp, to_numpy)
    bounces = scene.bounces if bounces is None else _checks.count("render()", "bounces",
                                                                   bounces)
    # ---- plan: the lighting the materials read ------------------------------------------
    estimator = scene.estimator if estimator is None else _checks.choice(
        "render()", "estimator", estimator, ESTIMATORS)
    if estimator == "unbiased":
        lighting, shaders = prepare_sampled_lighting(scene), SAMPLED_SHADERS
    else:
        lighting, shaders = prepare_lighting(scene), SHADERS
    # ---- more samples where a footprint spans two surfaces, or lit and unlit facets -----
    bright = estimator == "unbiased" and lighting is not None and bool(lighting.lights)
    edge_samples = edge_samples_for(edges, estimator, jitter, scene, bright)
    extra = None
    if edge_samples and scene.objects:
        extra = extra_samples((described, camera, closed_form), scene, view, closed_form,
                              edge_samples, light_boundary_direction(scene, lighting))
    # ---- trace and shade each pass's lanes, box filter (.passes) ------------------------
    def body(seed) -> mi.TensorXf:
        def radiance(lanes: Lanes) -> mi.Color3f:
            ray = camera_rays(view, lanes, jitter)
            return path_radiance(scene, lanes, ray, closed_form, rotation, lighting, bounces,
                                 shaders)
        return render_passes(radiance, int(view.width), int(view.height), spp, seed,
                             max_lanes, progress, to_numpy, extra)
    # Repeated calls replay recorded kernels (.frozen): the state is all the body reads.
    state = (Described(described, scene_arrays), camera, lighting, estimator, spp, rotation,
             jitter, closed_form, max_lanes, bounces, extra,
             None if closed_form else scene.mitsuba_scene())
    return frozen_render(body, state, seed, freeze=freeze and not (to_numpy or progress))


def _check_extent(view, spp: int, to_numpy: bool) -> None:
    """Refuse what 32-bit lane indices cannot address, or a tensor Dr.Jit cannot hold."""
    pixels = int(view.width) * int(view.height)
    if spp > LANE_LIMIT or pixels > LANE_LIMIT:
        raise ValueError(f"render(): {pixels} pixels at spp={spp}: both must be at most "
                         f"{LANE_LIMIT} (32-bit pixel and sample indices)")
    if 3 * pixels > LANE_LIMIT and not to_numpy:
        raise ValueError(f"render(): a {view.width}x{view.height} image has {3 * pixels} "
                         f"values, more than a Dr.Jit tensor holds ({LANE_LIMIT}); pass "
                         f"to_numpy=True for a host array")
