"""The render kernel contains only what the scene uses, shown with Dr.Jit's kernel history
(``dr.kernel_history`` under ``JitFlag.KernelHistory``): the ``operation_count``
of the shading kernel grows when a bump map, glass or lights are added, and a grad-enabled
environment adds nothing to the forward kernel while non-optimised tensors are never tracked."""

import drjit as dr
import mitsuba as mi
import numpy as np

from diffenv.maps import LatLongMap
from diffenv.render import render
from diffenv.render.conditional import plain_shading
from diffenv.scene import Camera, Light, Material, Scene, SceneObject
from diffenv.shading.bump import HeightMap


def _env(data=None):
    if data is None:
        data = np.random.default_rng(0).random((8, 16, 3)).astype(np.float32)
    return LatLongMap(data)


def _scene(material="mirror", bump=False, lights=0, environment=True):
    height = HeightMap(np.random.default_rng(1).random((8, 8)).astype(np.float32), 0.01) \
        if bump else None
    return Scene([Camera(width=16, height=16)],
                 [SceneObject("sphere", Material(material), bump=height)],
                 environment=_env() if environment else None,
                 lights=[Light("point", position=(1.0, 1.0, 3.0 + i)) for i in range(lights)])


def _render_ops(scene, spp=1) -> int:
    """operation_count of the largest JIT kernel of one render (the shading kernel)."""
    dr.eval()                      # nothing pending from earlier code may join the kernel
    dr.kernel_history_clear()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        image = render(scene, spp=spp)
        dr.eval(image)
        history = dr.kernel_history([dr.KernelType.JIT])
    return max(k["operation_count"] for k in history)


def test01_bump_code_only_with_bump():
    """Adding a bump map to the same mirror sphere adds operations; without it there are none."""
    plain, bumped = _render_ops(_scene()), _render_ops(_scene(bump=True))
    assert bumped > plain, f"with bump {bumped} ops, without {plain}"


def test02_refraction_code_only_with_glass():
    """A glass sphere's kernel is larger than the same mirror sphere's (refraction, Fresnel and
    a second environment lookup are generated only for glass)."""
    mirror, glass = _render_ops(_scene("mirror")), _render_ops(_scene("glass"))
    assert glass > mirror, f"glass {glass} ops, mirror {mirror}"


def test03_light_loop_only_with_lights():
    """A diffuse sphere's kernel grows with each light, and is tiny without lights or
    environment (no light code, no lookup code)."""
    counts = [_render_ops(_scene("diffuse", lights=n, environment=False)) for n in range(3)]
    assert counts[0] < counts[1] < counts[2], f"ops for 0, 1, 2 lights: {counts}"
    # Without lights and environment, a diffuse object is black: the kernel only casts rays.
    assert counts[0] < counts[1] / 4, f"ops for 0, 1 lights: {counts[:2]}"


def test04_no_mitsuba_dispatch_without_second_object():
    """Object dispatch (shape index comparison) appears only with more than one object."""
    one = _render_ops(_scene())
    two = _scene()
    two.objects.append(SceneObject("sphere", Material("mirror"), translate=(3.0, 0.0, 0.0)))
    assert _render_ops(two) > one, "two objects should add the dispatch code"


def test05_gradient_tracking_only_for_grad_enabled_tensors():
    """A grad-enabled environment leaves the forward kernel unchanged and makes the image
    differentiable; with nothing grad-enabled the image carries no AD graph, and the
    backward pass for the environment alone is smaller than for environment plus heights.
    (A differentiated render shades with plain masks, diffenv.render.conditional, so the
    untracked kernel it is compared with is rendered the same way.)"""
    plain = _scene(bump=True)
    with plain_shading():
        plain_ops = _render_ops(plain)
    assert _render_ops(plain) != plain_ops, "the symbolic conditionals left the kernel alone"
    data = mi.TensorXf(np.asarray(plain.environment.data))
    dr.enable_grad(data)
    tracked = _scene(bump=True)
    tracked.environment = LatLongMap(data)
    assert _render_ops(tracked) == plain_ops, "gradient tracking changed the forward kernel"
    assert not dr.grad_enabled(render(plain)), "an image without grad-enabled maps is tracked"
    assert dr.grad_enabled(render(tracked)), "the environment gradient is lost"

    def backward_ops(scene) -> int:
        image = render(scene)
        dr.eval()
        dr.kernel_history_clear()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
            dr.backward(dr.sum(image.array))
            dr.eval()
            history = dr.kernel_history([dr.KernelType.JIT])
        return sum(k["operation_count"] for k in history)

    env_only = backward_ops(tracked)
    heights = mi.TensorXf(np.asarray(tracked.objects[0].bump.data))
    dr.enable_grad(heights)
    tracked.objects[0].bump = HeightMap(heights, 0.01)
    both = backward_ops(tracked)
    assert env_only < both, f"backward ops: environment only {env_only}, with heights {both}"


def _render_kernels(scene, **kwargs) -> list:
    """(operation_count, IR text) of every JIT kernel of one render."""
    dr.eval()
    dr.kernel_history_clear()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        dr.eval(render(scene, **kwargs))
        history = dr.kernel_history([dr.KernelType.JIT])
    return [(k["operation_count"], k["ir"].getvalue()) for k in history]


def test06_bounce_loop_only_where_a_path_can_meet_a_surface_twice():
    """The default ``bounces = 8`` costs nothing on one convex object: the kernels of a mirror
    sphere, a rotated mirror cube and a single-interface glass sphere are those of
    ``bounces = 1`` (same operation counts, no loop). Two mirror spheres, the inside of an
    open cylinder and a solid glass sphere hold the symbolic bounce loop."""
    label = "Symbolic loop: diffenv bounces"
    env = _env()
    for material, shape in (("mirror", "sphere"), ("mirror", "cube"), ("glass", "sphere")):
        obj = SceneObject(shape, Material(material, interfaces="single"), rotate=(20, 30, 0))
        scene = Scene([Camera(width=16, height=16)], [obj], environment=env)
        render(scene)        # builds the Mitsuba scene of the cube (two more ops, once)
        default, classic = _render_kernels(scene), _render_kernels(scene, bounces=1)
        assert [ops for ops, _ in default] == [ops for ops, _ in classic], (shape, material)
        assert not any(label in ir for _, ir in default), f"{shape} {material}: a loop"
    looped = [
        [SceneObject("sphere", Material("mirror"), translate=(-1.1, 0, 0)),
         SceneObject("sphere", Material("mirror"), translate=(1.1, 0, 0))],
        [SceneObject("cylinder", Material("mirror"), rotate=(-90, 0, 0))],
        [SceneObject("sphere", Material("glass"))]]
    for objects in looped:
        scene = Scene([Camera(width=16, height=16)], objects, environment=env)
        assert any(label in ir for _, ir in _render_kernels(scene)), objects[0].shape
        assert not any(label in ir for _, ir in _render_kernels(scene, bounces=1))


def test07_unbiased_estimator_leaves_out_what_the_map_and_object_do_not_need():
    """The unbiased rough mirror's kernel has the bright set's sampling only when the map has
    one (a sun), and the bump visibility rules only with a bump map; the prefiltered preview
    has no sampling code (its kernel is the same with and without a sun)."""
    def ops(data, bump=False, estimator="unbiased"):
        scene = _scene("rough_mirror", bump=bump)
        scene.environment = _env(data)
        scene.estimator = estimator
        return _render_ops(scene)
    calm = np.full((8, 16, 3), 0.5, np.float32)
    sunny = calm.copy()
    sunny[2, 3] = 1e4
    no_sun, sun = ops(calm), ops(sunny)
    assert sun > no_sun, f"with a sun {sun} ops, without {no_sun}"
    assert ops(sunny, bump=True) > sun
    assert ops(sunny, estimator="prefiltered") == ops(calm, estimator="prefiltered")


def test08_new_texels_reuse_the_compiled_kernels():
    """A map with new texel values (an optimiser step, a perturbed sun) renders with the
    kernels compiled for the previous one: the samplers' data-dependent scalars (the bright
    set's cap, its size) are kernel inputs, not literals. Unfrozen, as a fit renders."""
    rng = np.random.default_rng(3)
    sunny = np.full((8, 16, 3), 0.5, np.float32)
    sunny[2, 3] = 1e4
    scene = _scene("rough_mirror")

    def compiled(data) -> list:
        scene.environment = _env(data)
        dr.eval()
        dr.kernel_history_clear()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
            dr.eval(render(scene, spp=2, freeze=False))
            history = dr.kernel_history([dr.KernelType.JIT])
        return [k for k in history if not k.get("cache_hit", False)]
    compiled(sunny)
    for _ in range(2):
        perturbed = sunny * (1 + 0.05 * rng.standard_normal(sunny.shape)).astype(np.float32)
        fresh = compiled(np.maximum(perturbed, 0))
        assert not fresh, f"{len(fresh)} kernels compiled anew for new texels"


def test09_a_first_render_builds_its_light_tables_with_few_kernels():
    """Start-up is mostly compilation (every kernel, however small, costs milliseconds of LLVM
    time): the bright set's and the sky technique's tables are built on the host from one
    array of cell luminances, and their lookups share a kernel. A first unbiased render of a
    rough mirror under a sunny cube map and a sunny lat-long map runs at most 16 distinct
    kernels (14 and 13 now; with the tables built by Dr.Jit reductions, scans and scatters
    it was 34, whatever the map's data)."""
    from diffenv import procedural
    from diffenv.maps import CubeMap
    from diffenv.sampling import clear_sampler_cache
    sunny = np.full((8, 16, 3), 0.5, np.float32)
    sunny[2, 3] = 1e4
    scene = _scene("rough_mirror")
    for environment in (procedural.bake(CubeMap, (6, 16, 16, 3), procedural.Sky()),
                        _env(sunny)):
        clear_sampler_cache()
        scene.environment = environment
        dr.eval()
        dr.kernel_history_clear()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
            dr.eval(render(scene, spp=2, freeze=False))
            history = dr.kernel_history([dr.KernelType.JIT])
        kernels = {k["hash"] for k in history}
        assert len(kernels) <= 16, f"{type(environment).__name__}: {len(kernels)} kernels"
