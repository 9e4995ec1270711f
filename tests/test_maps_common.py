"""Behaviour shared by every environment map through the base class (diffenv/maps/base.py),
the conversion registry (diffenv/maps/convert.py), and the maps' import structure."""

import ast
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import diffenv
from diffenv.maps import CubeMap, CylinderMap, LatLongMap, SphereMap, convert
from diffenv.testing import assert_invalid_directions_black

MAPS = {
    "cube": lambda rng: CubeMap(rng.random((6, 8, 8, 3), dtype=np.float32)),
    "latlong": lambda rng: LatLongMap(rng.random((8, 16, 3), dtype=np.float32)),
    "cylinder": lambda rng: CylinderMap(rng.random((8, 16, 3), dtype=np.float32)),
    "sphere": lambda rng: SphereMap(rng.random((16, 16, 3), dtype=np.float32)),
}


@pytest.mark.parametrize("kind", sorted(MAPS))
def test01_assume_unit_is_the_same_lookup(kind, np_rng):
    """lookup(d, assume_unit=True) (the renderer's fast path) equals the length-robust lookup
    for unit directions, and still returns black for zero, NaN and infinite ones."""
    env = MAPS[kind](np_rng)
    d = np_rng.normal(size=(3, 500)).astype(np.float32)
    d /= np.linalg.norm(d, axis=0)
    d = np.concatenate([d, np.array([[0, np.nan, np.inf], [0, 0, 0], [0, 1, 0]], np.float32)],
                       axis=1)
    fast = np.array(env.lookup(mi.Vector3f(d), assume_unit=True))
    robust = np.array(env.lookup(mi.Vector3f(d)))
    # the robust path divides by the largest component before normalising: the unit vectors
    # it then uses differ by a few ulp, which bilinear weights pass on at ~1e-6 of a texel
    np.testing.assert_allclose(fast, robust, atol=2e-5)
    assert np.all(fast[:, -3:] == 0), fast[:, -3:]


@pytest.mark.parametrize("kind", sorted(MAPS))
def test02_rotated_lookup_is_one_lazy_kernel(kind, np_rng):
    """A lookup through a to_world rotation records lazily (no kernel runs before dr.eval, i.e.
    no host round trip through numpy) and then evaluates as a single kernel."""
    data = MAPS[kind](np_rng).data
    rotation = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], np.float32)   # 90° about z
    env = type(MAPS[kind](np_rng))(data, to_world=rotation) if kind != "sphere" else \
        SphereMap(data, to_eye=rotation.T)
    d = mi.Vector3f(np_rng.normal(size=(3, 64)).astype(np.float32))
    dr.eval(d)
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        dr.kernel_history_clear()
        color = env.lookup(d)
        launched_before_eval = len(dr.kernel_history([dr.KernelType.JIT]))
        dr.eval(color)
        launched = len(dr.kernel_history([dr.KernelType.JIT]))
    assert launched_before_eval == 0 and launched == 1, (launched_before_eval, launched)


@pytest.mark.parametrize("kind", sorted(MAPS))
def test03_conversions_stay_lazy(kind, np_rng):
    """Converting a map records the resampling without running anything (no finiteness check
    and host sync on library-derived data), so a fit can convert every iteration for free;
    user data is still checked (NaN texels are refused)."""
    env = MAPS[kind](np_rng)
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        dr.kernel_history_clear()
        converted = [env.to_cube(4), env.to_latlong(4), env.to_cylinder(4), env.to_sphere(4)]
        launched = len(dr.kernel_history([dr.KernelType.JIT]))
    assert launched == 0, f"{launched} kernels ran while converting"
    assert all(np.all(np.isfinite(np.array(c.data))) for c in converted)
    bad = np.array(env.data)
    bad.flat[0] = np.nan
    with pytest.raises(ValueError, match="must be finite"):
        type(env)(mi.TensorXf(bad)) if kind != "sphere" else SphereMap(mi.TensorXf(bad))


def _module_imports(package: Path) -> dict[str, set[str]]:
    """Module-level imports among the modules of ``package`` (sibling names, no functions)."""
    graph = {}
    for path in sorted(package.glob("*.py")):
        module = path.stem
        siblings = set()
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.ImportFrom) and node.level == 1:
                if node.module:
                    siblings.add(node.module.split(".")[0])
                else:
                    siblings.update(alias.name for alias in node.names)
        graph[module] = siblings - {module}
    return graph


@pytest.mark.parametrize("package", ["maps", "procedural"])
def test04_no_import_circle(package):
    """No module of diffenv.maps / diffenv.procedural imports, at module level, a module that
    imports it back (directly or through others); base.py imports no map subclass."""
    graph = _module_imports(Path(diffenv.__file__).parent / package)
    assert graph, f"no modules found in {package}"
    # Kahn's algorithm: a graph is acyclic iff repeatedly removing modules without imports
    # (within the package) empties it. __init__ re-exports everything and is imported by none.
    remaining = {m: {d for d in deps if d in graph and d != "__init__"}
                 for m, deps in graph.items()}
    while True:
        leaves = [m for m, deps in remaining.items() if not deps]
        if not leaves:
            break
        for leaf in leaves:
            del remaining[leaf]
        for deps in remaining.values():
            deps.difference_update(leaves)
    assert not remaining, f"import circle among {sorted(remaining)}"
    if package == "maps":
        assert not graph["base"] & {"cube", "latlong", "cylinder", "sphere", "prefilter"}


def test05_conversion_registry():
    """Every map class registers its kind; each to_* method returns that class."""
    assert convert.MAP_TYPES == {"cube": CubeMap, "latlong": LatLongMap,
                                 "cylinder": CylinderMap, "sphere": SphereMap}
    env = LatLongMap(np.ones((4, 8, 3), np.float32))
    assert type(env.to_cube(2)) is CubeMap and type(env.to_latlong(2)) is LatLongMap
    assert type(env.to_cylinder(2)) is CylinderMap and type(env.to_sphere(2)) is SphereMap
    # NumPy integers are integers; bad sizes name the method and the parameter.
    assert env.to_cube(np.int64(3)).resolution == 3
    with pytest.raises(ValueError, match=r"to_latlong\(\): height must be an integer >= 2, got 1"):
        env.to_latlong(1)
    with pytest.raises(ValueError, match=r"map_type\(\): kind must be one of 'cube'"):
        convert.map_type("octahedral")


#: (map class, data, error, message pattern): data every map must refuse, naming what it got.
BAD_DATA = [
    (CubeMap, np.zeros((6, 4, 3, 3), np.float32), ValueError,
     r"expected data of shape \[6, N, N, C\].*got \[6, 4, 3, 3\].*must be square"),
    (CubeMap, np.zeros((5, 4, 4, 3), np.float32), ValueError, r"got \[5, 4, 4, 3\] \(5 faces"),
    (CubeMap, np.zeros((4, 4), np.float32), ValueError,
     r"CubeMap.data: expected data .*got \[4, 4\] \(2-D data"),
    (CubeMap, np.zeros((6, 4, 4, 2), np.float32), ValueError,
     r"C in \(1, 3\).*got shape \[6, 4, 4, 2\]"),
    (CubeMap, np.zeros((6, 4, 4, 3), np.uint8), TypeError, r"must be floating point.*uint8"),
    (CubeMap, np.full((6, 2, 2, 3), np.nan, np.float32), ValueError, r"must be finite"),
    (CubeMap, np.zeros((6, 0, 0, 3), np.float32), ValueError, r"face resolution must be in 1\.\."),
    (LatLongMap, np.zeros((4, 8), np.float32), ValueError, r"expected data of shape \[H, W, C\]"),
    (LatLongMap, np.full((4, 8, 3), -0.5, np.float32), ValueError,
     r"LatLongMap.data: data must be finite and >= 0 \(radiance\); 96 entries are negative"),
    (CubeMap, "sky.exr", TypeError, r"got the file path 'sky.exr'.*CubeMap.from_file\(path\)"),
    (LatLongMap, np.zeros((4, 8, 2), np.float32), ValueError,
     r"C in \(1, 3\).*got shape \[4, 8, 2\]"),
    (LatLongMap, np.zeros((4, 8, 3), np.uint8), TypeError, r"must be floating point.*uint8"),
    (LatLongMap, np.full((4, 8, 3), np.nan, np.float32), ValueError, r"must be finite"),
    (CylinderMap, np.zeros((4, 8), np.float32), ValueError,
     r"expected data of shape \[H, W, C\], got"),
    (CylinderMap, np.zeros((4, 8, 4), np.float32), ValueError,
     r"C in \(1, 3\).*got shape \[4, 8, 4\]"),
    (CylinderMap, np.zeros((4, 8, 3), np.int32), TypeError, r"must be floating point.*int32"),
    (CylinderMap, np.full((4, 8, 3), np.inf, np.float32), ValueError, r"must be finite"),
    (SphereMap, np.zeros((4, 4), np.float32), ValueError, r"expected data of shape \[N, N, C\]"),
    (SphereMap, np.zeros((4, 6, 3), np.float32), ValueError,
     r"\(square\), got shape \[4, 6, 3\]"),
    (SphereMap, np.zeros((4, 4, 2), np.float32), ValueError, r"C in \(1, 3\)"),
    (SphereMap, np.zeros((4, 4, 3), np.uint16), TypeError, r"must be floating point.*uint16"),
    (SphereMap, np.full((4, 4, 3), -np.inf, np.float32), ValueError, r"must be finite"),
]


@pytest.mark.parametrize("cls, data, error, match", BAD_DATA,
                         ids=[f"{c.__name__}-{k}" for k, (c, *_) in enumerate(BAD_DATA)])
def test06_bad_data(cls, data, error, match):
    """Wrong shapes, channel counts, dtypes and non-finite data are refused with messages
    naming data, what was received and what is allowed."""
    with pytest.raises(error, match=match):
        cls(data)


@pytest.mark.parametrize("cls, shape, bad", [
    (CubeMap, (6, 2, 2, 3), "cubic"), (LatLongMap, (4, 8, 3), "cubic"),
    (CylinderMap, (2, 4, 3), "bilinear"), (SphereMap, (4, 4, 3), "trilinear")],
    ids=lambda v: getattr(v, "__name__", None))
def test07_unknown_filter(cls, shape, bad):
    """An unknown filter is refused, naming the constructor, the parameter and the choices."""
    with pytest.raises(ValueError, match=rf"{cls.__name__}.__init__\(\): filter must be one of "
                                         rf"'linear', 'nearest', got '{bad}'"):
        cls(np.zeros(shape, np.float32), filter=bad)


@pytest.mark.parametrize("cls, shape, seed", [(CylinderMap, (4, 8, 3), 3),
                                              (SphereMap, (6, 6, 3), 5)],
                         ids=lambda v: getattr(v, "__name__", None))
def test08_invalid_directions(cls, shape, seed):
    """Zero/NaN/Inf directions give 0 and no NaN gradient (both filters); the lat-long and
    cube maps check this with their polar and degenerate cases (their own test files)."""
    img = np.random.default_rng(seed).random(shape).astype(np.float32)
    assert_invalid_directions_black(cls, img)


@pytest.mark.parametrize("cls, shape", [(CubeMap, (6, 4, 4, 3)), (LatLongMap, (6, 12, 3)),
                                        (CylinderMap, (6, 12, 3))])
def test09_texel_directions_look_up_their_own_texel(cls, shape):
    """``texel_directions()`` gives unit directions whose nearest lookup is the texel itself
    (each texel holds its own index): a layout or axis mix-up would read another texel.
    Left out: a lat-long map's first and last rows, whose centres all lie on a pole in
    Mitsuba's envmap convention (any of them is that direction's texel), and sphere maps,
    whose corners outside the disk clamp to one direction."""
    count = int(np.prod(shape[:-1]))
    data = np.repeat(np.arange(count, dtype=np.float32).reshape(shape[:-1] + (1,)), 3, -1)
    env = cls(data, filter="nearest")
    directions = env.texel_directions()
    assert directions.shape == shape[:-1] + (3,)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=-1), 1, rtol=1e-6)
    flat = directions.reshape(-1, 3)
    found = env.lookup(mi.Vector3f(*(mi.Float(flat[:, k]) for k in range(3))))
    off_pole = np.abs(flat[:, 1]) < 1 - 1e-6
    assert off_pole.sum() >= count * 2 // 3
    np.testing.assert_array_equal(np.asarray(found.x)[off_pole], np.arange(count)[off_pole])
