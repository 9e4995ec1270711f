"""What may not happen while a frozen render records or replays (diffenv.render.frozen).

Each test failed before its guard existed: a replay after ``dr.flush_kernel_cache`` ran freed
kernel code (a segfault), a garbage collection during a recording aborted the process, more
than 64 plans made Dr.Jit warn of re-recordings. The first two run in a subprocess, so a
crash fails the test instead of ending the suite.
"""

import gc
import subprocess
import sys
import textwrap
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from diffenv.maps import LatLongMap
from diffenv.render import frozen, render
from diffenv.render.passes import MAX_LANES
from diffenv.scene import Camera, Material, Scene, SceneObject

ROOT = Path(__file__).resolve().parents[1]

#: A mirror sphere under a random sky, shared by the subprocess scripts and the tests here.
SCENE = """
import numpy as np
import diffenv
import drjit as dr
import mitsuba as mi
from diffenv.maps import LatLongMap
from diffenv.render import render
from diffenv.render.passes import MAX_LANES
from diffenv.scene import Camera, Material, Scene, SceneObject
env = LatLongMap(np.random.default_rng(0).random((8, 16, 3)).astype(np.float32))
scene = Scene([Camera(width=8, height=8)], [SceneObject("sphere", Material("mirror"))],
              environment=env)
expected = np.asarray(render(scene, seed=3, freeze=False))
"""


def _mirror_scene():
    env = LatLongMap(np.random.default_rng(0).random((8, 16, 3)).astype(np.float32))
    return Scene([Camera(width=8, height=8)], [SceneObject("sphere", Material("mirror"))],
                 environment=env)


def _run(script: str) -> str:
    """Run ``SCENE`` + ``script`` in a fresh interpreter; fail on a crash, return stdout."""
    done = subprocess.run([sys.executable, "-c", SCENE + textwrap.dedent(script)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, (done.returncode, done.stderr[-2000:])
    return done.stdout


def test_a_replay_after_a_kernel_cache_flush_runs_no_freed_code():
    """Dr.Jit 1.5 replays the kernels copied into a recording and checks only that the same
    kernel is in the cache again; two plans that differ in ``max_lanes`` alone (one pass
    each) share their kernels, so the second recompiles the first's after a flush."""
    out = _run("""
        for _ in range(3):                       # traced, recorded, replayed
            render(scene, seed=1)
        dr.flush_kernel_cache()
        for k in range(8):                       # other kernels where the freed ones were
            dr.eval(dr.sin(dr.arange(mi.Float, 64) * (k + 2)))
        for _ in range(3):                       # the same kernels compiled again
            render(scene, seed=2, max_lanes=MAX_LANES - 1)
        images = [np.asarray(render(scene, seed=3)) for _ in range(5)]
        print(all(np.array_equal(image, expected) for image in images))
    """)
    assert out.split() == ["True"], out
    assert hasattr(dr.flush_kernel_cache, "diffenv_unwrapped")


def test_garbage_collected_during_a_recording_does_not_abort():
    """A reference cycle holding an array imported from numpy, collected while the body is
    traced for a recording, would enqueue a host function from its release callback (Dr.Jit
    aborts the process); a collection at nearly every allocation (threshold 1) makes that
    certain. Collected after the recording instead, with the same images."""
    out = _run("""
        import gc
        import diffenv.render as module

        class Cycle:
            def __init__(self, payload):
                self.me, self.payload = self, payload

        passes = module.render_passes

        def passes_making_garbage(*args):
            Cycle(mi.TensorXf(np.ones((4, 4), np.float32)))       # unreachable at once
            return passes(*args)

        module.render_passes = passes_making_garbage
        gc.set_threshold(1)
        images = [np.asarray(render(scene, seed=3)) for _ in range(3)]
        gc.set_threshold(700)
        print(all(np.array_equal(image, expected) for image in images), gc.isenabled())
    """)
    assert out.split() == ["True", "True"], out


def test_many_plans_are_each_recorded_once_without_a_warning(capfd):
    """Each plan has its own frozen function: 70 plans recorded once each are 70 recordings,
    not one function "recorded 70 times" (Dr.Jit's warning past ``warn_after``)."""
    scene = _mirror_scene()
    frozen.clear_frozen()
    capfd.readouterr()
    for k in range(70):
        for _ in range(2):                       # traced, recorded
            render(scene, seed=k, max_lanes=MAX_LANES - k)
    assert frozen.recordings() == 70
    err = capfd.readouterr().err
    assert "recorded" not in err, err[-500:]
    frozen.clear_frozen()


def _compressing_body(state):
    """A body Dr.Jit records anew on every call (a ``dr.compress`` whose size a dry run
    cannot infer), reading only ``state`` and its seed."""
    calls = []

    def body(seed):
        calls.append(seed)
        x = state[0]
        chosen = dr.gather(mi.Float, x, dr.compress(x > 0.5))
        return dr.sum(chosen) + mi.Float(seed)
    return body, calls


def test_a_plan_recorded_anew_on_every_call_is_traced_after_a_few(capfd):
    """After ``RERECORDS`` recordings a plan is traced: no more recordings nor Dr.Jit
    messages, and the same values as unfrozen calls."""
    x = mi.Float(np.random.default_rng(1).random(64).astype(np.float32))
    body, _ = _compressing_body((x,))
    frozen.clear_frozen()
    values = [float(frozen.frozen_render(body, (x,), seed)[0]) for seed in range(10)]
    assert frozen.recordings() == frozen.RERECORDS
    capfd.readouterr()
    later = [float(frozen.frozen_render(body, (x,), seed)[0]) for seed in range(10, 14)]
    assert frozen.recordings() == frozen.RERECORDS and capfd.readouterr().err == ""
    expected = [float(body(seed)[0]) for seed in range(14)]
    # a float32 sum of ~32 values in [0.5, 1) plus the seed: orders of summation may differ
    # between a recording and a trace, so 1e-5 relative
    np.testing.assert_allclose(values + later, expected, rtol=1e-5)


def test_a_recording_that_raises_falls_back_to_a_traced_call(capfd):
    """A body that raises while recorded (here on purpose, under Dr.Jit's FreezingScope flag)
    gives the traced result, with no message, and its plan is traced from then on; an error
    the body also raises when traced keeps its own type, a Ctrl-C stays a KeyboardInterrupt."""
    calls = []

    def body(seed):
        calls.append(seed)
        if dr.flag(dr.JitFlag.FreezingScope):
            raise ValueError("not recordable")
        return dr.arange(mi.Float, 4) + mi.Float(seed)
    frozen.clear_frozen()
    capfd.readouterr()
    values = [np.asarray(frozen.frozen_render(body, ("raising",), s)) for s in range(4)]
    for seed, value in enumerate(values):
        assert np.array_equal(value, np.arange(4) + seed)
    assert len(calls) == 5 and frozen.recordings() == 0    # one failed recording, 4 traces
    assert capfd.readouterr().err == ""
    for error in (ValueError, KeyboardInterrupt):
        def failing(seed, error=error):
            raise error("from the body")
        frozen.frozen_render(lambda seed: mi.Float(seed), (error.__name__,), 0)
        with pytest.raises(error):
            frozen.frozen_render(failing, (error.__name__,), 1)   # its recording call
    assert gc.isenabled()
    frozen.clear_frozen()
