"""The command line: every seed scene renders (small, via --width/--height), PNG and EXR
outputs read back, bad input exits with status 2 and a one-line message and writes nothing,
``diffenv demo`` writes images and a timing table, and ``python -m diffenv`` runs."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from diffenv.cli import main
from diffenv.io import read_image, write_image

SCENES_DIR = Path(__file__).resolve().parent.parent / "scenes"
SEED_SCENES = ("room_cube", "mirror_sphere", "glass_sphere", "bump_quad", "orange", "sphere_map",
               "solid_glass_sphere", "two_mirror_spheres", "room_proxy")


@pytest.mark.parametrize("name", SEED_SCENES)
def test01_every_seed_scene_renders(tmp_path, name, capsys):
    """`diffenv render SCENE -o out.png` succeeds for each seed scene, at 24×16."""
    out = tmp_path / f"{name}.png"
    status = main(["render", str(SCENES_DIR / f"{name}.toml"), "-o", str(out), "--spp", "4",
                   "--width", "24", "--height", "16"])
    assert status == 0, capsys.readouterr().err
    image = read_image(out)
    assert image.shape[:2] == (16, 24), image.shape
    assert image.max() > 0, f"{name} rendered black"


def test02_exr_is_linear_and_light_angle_moves_the_light(tmp_path):
    """EXR output holds the linear render; --light-angle changes the bump quad's shading."""
    paths = [tmp_path / "a.exr", tmp_path / "b.exr"]
    for path, angle in zip(paths, ("0", "120")):
        assert main(["render", str(SCENES_DIR / "bump_quad.toml"), "-o", str(path),
                     "--width", "16", "--height", "16", "--light-angle", angle]) == 0
    a, b = read_image(paths[0]), read_image(paths[1])
    assert a.dtype == np.float32 and a.shape == (16, 16, 3)
    # the light moves to the other side: the mean image changes by far more than rounding
    assert np.abs(a - b).mean() > 1e-2, np.abs(a - b).mean()


@pytest.mark.parametrize("args, message", [
    (["render", "missing.toml", "-o", "{out}"], "not found"),
    (["render", "{bad_toml}", "-o", "{out}"], "TOML"),
    (["render", "{unknown_key}", "-o", "{out}"], "materail"),
    (["render", "{good}", "-o", "{out}", "--spp", "0"], "spp"),
    (["render", "{good}", "-o", "{out}", "--backend", "metal"], "backend"),
    (["render", "{good}", "-o", "{out}", "--camera", "3"], "camera"),
    (["render", "{good}", "-o", "{tif}"], ".tif"),
])
def test03_bad_input_exits_2_without_output(tmp_path, capsys, args, message):
    """Bad input: exit status 2, a message on stderr naming the problem, no traceback, and no
    output file."""
    (tmp_path / "bad.toml").write_text("[camera\n", encoding="utf-8")
    (tmp_path / "unknown.toml").write_text(
        "[[objects]]\nshape = 'sphere'\nmaterail = 'mirror'\n", encoding="utf-8")
    fill = {"out": str(tmp_path / "out.png"), "tif": str(tmp_path / "out.tif"),
            "bad_toml": str(tmp_path / "bad.toml"), "unknown_key": str(tmp_path / "unknown.toml"),
            "good": str(SCENES_DIR / "room_cube.toml")}
    status = main([a.format(**fill) for a in args])
    err = capsys.readouterr().err
    assert status == 2, err
    assert message in err and "Traceback" not in err, err
    assert not any(tmp_path.glob("out.*")), list(tmp_path.iterdir())


def test04_demo_writes_images_and_table(tmp_path):
    """demo(out_dir) renders the demo scenes to PNG and EXR with a time table (the Mitsuba
    comparison it adds is covered by test06 through the same compare command)."""
    from diffenv.commands.demo import DEMO_SCENES, demo
    rows = demo(tmp_path / "demo", spp=1, compare_scene=None)
    assert [r["scene"] for r in rows] == list(DEMO_SCENES)
    assert "room_cube" in DEMO_SCENES and "mirror_sphere" in DEMO_SCENES
    table = (tmp_path / "demo" / "demo.md").read_text(encoding="utf-8")
    assert "| room_cube |" in table and "| mirror_sphere |" in table, table
    for row in rows:
        assert (tmp_path / "demo" / row["png"]).is_file()
        assert read_image(tmp_path / "demo" / row["exr"]).shape == (256, 256, 3)


def test05_python_dash_m_diffenv(tmp_path):
    """`python -m diffenv` runs the same CLI (here: an error exit, the quickest real run)."""
    result = subprocess.run([sys.executable, "-m", "diffenv", "render", "missing.toml", "-o",
                             str(tmp_path / "x.png")], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 2, result.stderr
    assert "not found" in result.stderr and "Traceback" not in result.stderr, result.stderr


def test06_compare_and_fit_are_wired(tmp_path, capsys, monkeypatch):
    """`diffenv compare` runs end to end on the room scene (tiny: 12² pixels, few spp) and writes
    its table, CSV and plot; `diffenv fit` is registered and rejects a bad lr with status 2."""
    monkeypatch.setenv("DIFFENV_CACHE", str(tmp_path / "cache"))   # keep the user's cache clean
    out = tmp_path / "cmp"
    status = main(["compare", str(SCENES_DIR / "room_cube.toml"), "--size", "12",
                   "--diffenv-spp", "1", "4", "--mitsuba-budget", "4", "--reference-spp", "16",
                   "--repeats", "3", "-o", str(out)])
    assert status == 0, capsys.readouterr().err
    for name in ("table.md", "measurements.csv", "error_vs_time.png"):
        assert (out / name).is_file(), sorted(p.name for p in out.iterdir())
    # A real target at the camera's size, so that the lr is the only bad input.
    target = tmp_path / "target.exr"
    write_image(target, np.full((256, 256, 3), 0.5, np.float32))
    status = main(["fit", str(SCENES_DIR / "room_cube.toml"), "--targets", str(target),
                   "--param", "environment", "--lr", "-1", "-o", str(tmp_path / "fit")])
    err = capsys.readouterr().err
    assert status == 2 and "Traceback" not in err, err
    assert re.search(r"\blr\b.*got -1", err), err


@pytest.mark.parametrize("args, message", [
    (["compare", "{good}", "--size", "0", "-o", "{tmp}/c"],
     "--size must be an integer >= 1, got 0"),
    (["compare", "{good}", "--repeats", "2", "-o", "{tmp}/c"],
     "--repeats must be an integer >= 3, got 2"),
    (["compare", "{good}", "-o", "{tmp}/afile"], "exists and is not a folder"),
    (["render", "{good}", "-o", "{tmp}/adir.png", "--width", "8", "--height", "8"],
     "adir.png"),
])
def test07_more_bad_arguments_exit_2(tmp_path, capsys, args, message):
    """Bad compare counts, an output folder that is a file, an output file that is a folder:
    one message, status 2, no traceback (OSError included), checked before any rendering."""
    (tmp_path / "afile").write_text("x")
    (tmp_path / "adir.png").mkdir()
    fill = {"good": str(SCENES_DIR / "room_cube.toml"), "tmp": str(tmp_path)}
    status = main([a.format(**fill) for a in args])
    err = capsys.readouterr().err
    assert status == 2 and message in err and "Traceback" not in err, err


@pytest.mark.parametrize("argv", [
    ["render", "s.toml", "-o", "out.png"],
    ["compare", "s.toml"],
    ["fit", "s.toml", "--targets", "t.exr", "-o", "fit"],
    ["demo", "-o", "demo"],
])
def test08_every_subcommand_takes_the_backend_option(argv):
    """Every subcommand takes the one shared --backend option (after its own arguments too) and
    leaves it unset by default."""
    from diffenv.cli import COMMANDS, build_parser
    assert argv[0] in COMMANDS
    parser = build_parser()
    assert parser.parse_args(argv).backend is None
    assert parser.parse_args(argv + ["--backend", "llvm"]).backend == "llvm"
    assert parser.parse_args([argv[0], "--backend", "cuda"] + argv[1:]).backend == "cuda"


def test09_version_and_defaults_in_help(capsys):
    """--version names diffenv, Dr.Jit and Mitsuba; --help shows each option's default."""
    assert main(["--version"]) == 0
    assert re.match(r"diffenv \S+ \(Dr\.Jit \S+, Mitsuba \S+\)", capsys.readouterr().out)
    assert main(["render", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "--spp SPP samples per pixel (default: 1)" in text, text
    assert "--max-lanes N" in text and "(default: 16777216)" in text
    assert main(["compare", "--help"]) == 0
    assert "-o OUTPUT, --output OUTPUT" in capsys.readouterr().out


@pytest.mark.parametrize("error, status, message", [
    (RuntimeError("jit_var_counter(): tried to create an array with 4587520000 entries\nmore"),
     2, "diffenv: error: jit_var_counter(): tried to create an array with 4587520000 entries "
        "(... --debug shows the rest)"),
    (KeyboardInterrupt(), 130, "diffenv render: interrupted; no image was written"),
    (MemoryError("out of memory"), 2, "diffenv: error: out of memory"),
    (AttributeError("a bug"), 1, "diffenv: internal error: AttributeError: a bug (rerun with "
                                 "--debug for the traceback)"),
])
def test10_one_error_boundary(monkeypatch, capsys, error, status, message):
    """Whatever a command raises becomes one stderr line and an exit status (Dr.Jit/Mitsuba
    errors 2, Ctrl-C 130, a bug 1); --debug adds the traceback."""
    from diffenv.commands import render as render_command

    def fail(args):
        raise error
    monkeypatch.setattr(render_command, "run", fail)
    argv = ["render", str(SCENES_DIR / "orange.toml"), "-o", "x.png"]
    assert main(argv) == status
    assert capsys.readouterr().err.strip().splitlines() == [message]
    assert main(argv + ["--debug"]) == status
    err = capsys.readouterr().err
    assert "Traceback" in err and err.strip().splitlines()[-1].startswith(message.split(" (")[0])


def test11_width_alone_keeps_the_aspect(tmp_path, capsys):
    """--width without --height (and the reverse) keeps the camera's aspect ratio."""
    scene = tmp_path / "wide.toml"
    scene.write_text("[camera]\nwidth = 64\nheight = 32\n[[objects]]\nshape = 'sphere'\n"
                     "material = 'mirror'\n", encoding="utf-8")
    for args, shape in ((["--width", "16"], (8, 16)), (["--height", "5"], (5, 10))):
        assert main(["render", str(scene), "-o", str(tmp_path / "w.exr"), *args]) == 0, \
            capsys.readouterr().err
        assert read_image(tmp_path / "w.exr").shape[:2] == shape


def test12_mitsuba_log_is_quiet_unless_verbose(capfd):
    """Mitsuba's own warnings (raw and coloured, on stdout, mixed with the results) go through
    logging inside the CLI: hidden by default, one clean `diffenv: warning:` line on stderr
    with --verbose."""
    import mitsuba as mi
    from diffenv.cli import _messages

    def provoke():
        mi.load_dict({"type": "multijitter", "sample_count": 32})     # rounds up to 35
    provoke()
    assert "Sample count rounded up to 35" in capfd.readouterr().out    # Mitsuba's default
    with _messages(verbose=False):
        provoke()
    assert "Sample count" not in "".join(capfd.readouterr())
    with _messages(verbose=True):
        provoke()
    out, err = capfd.readouterr()
    assert "diffenv: warning: [MultijitterSampler] Sample count rounded up to 35" in err, err
    assert "\x1b[" not in err and "Sample count" not in out


def _target(tmp_path, size=16):
    path = tmp_path / "t.exr"
    write_image(path, np.full((size, size, 3), 0.5, np.float32))
    return str(path)


@pytest.mark.parametrize("extra, message", [
    (["--light-angles", "30"], "--light-angles rotates the scene's lights, but"),
    (["--views", "5"], "--views 5 asks for more targets per iteration than the 1 given"),
    (["--checkpoint-every", "0"], "--checkpoint-every must be an integer >= 1, got 0"),
    (["--width", "0"], "--width must be an integer >= 1, got 0"),
])
def test13_fit_flags_without_effect_or_bad_are_refused_by_flag_name(tmp_path, capsys, extra,
                                                                     message):
    status = main(["fit", str(SCENES_DIR / "mirror_sphere.toml"), "--targets",
                   _target(tmp_path), "--width", "16", "--height", "16", "-o",
                   str(tmp_path / "fit"), *extra])
    err = capsys.readouterr().err
    assert status == 2 and f"diffenv fit: {message}" in err, err
    assert not (tmp_path / "fit").exists()


def test14_fit_force_init_constant_sizes_and_previews(tmp_path, capsys):
    """--force overwrites a folder's checkpoint; --width/--height render at the targets' size;
    --init constant starts at the targets' mean (here 0.5, so one step stays near it); the
    fitted map gets a tone-mapped PNG preview beside its EXR."""
    out = tmp_path / "fit"
    out.mkdir()
    (out / "checkpoint.npz").write_bytes(b"old")
    status = main(["fit", str(SCENES_DIR / "mirror_sphere.toml"), "--targets",
                   _target(tmp_path), "--width", "16", "--height", "16", "--iterations", "1",
                   "--init", "constant", "--no-progress", "--force", "-o", str(out)])
    assert status == 0, capsys.readouterr().err
    assert (out / "checkpoint.npz").read_bytes() != b"old"
    env = read_image(out / "environment.exr")
    # one Adam step of lr 0.05 in log space from 0.5: within a factor exp(±0.06)
    assert np.allclose(env, 0.5, rtol=0.07), (env.min(), env.max())
    preview = read_image(out / "environment.png")
    assert preview.shape == env.shape and preview.max() > 0


def test15_fit_init_targets_of_a_height_map(tmp_path, capsys):
    """--init targets on a height map is photometric stereo: the diffuse orange under its
    point light at three light angles fits (exit 0, the heights written); the phong quad,
    whose highlight photometric stereo does not model, is refused in one line that says
    what the start needs."""
    scene = tmp_path / "orange.toml"
    scene.write_text((SCENES_DIR / "orange.toml").read_text().replace(
        'material = "phong"', 'material = "diffuse"').replace(
        "specular = [0.25, 0.25, 0.25]\nexponent = 60\n", ""))
    targets = []
    for index in range(3):
        path = tmp_path / f"t{index}.exr"
        write_image(path, np.full((16, 16, 3), 0.2, np.float32))
        targets.append(str(path))
    out = tmp_path / "fit"
    status = main(["fit", str(scene), "--targets", *targets, "--cameras", "0", "0", "0",
                   "--light-angles", "-40", "0", "40", "--param", "objects.0.bump",
                   "--init", "targets", "--iterations", "1", "--width", "16", "--height",
                   "16", "--no-progress", "-o", str(out)])
    assert status == 0, capsys.readouterr().err
    capsys.readouterr()
    heights = np.load(out / "objects_0_bump.npy")
    assert heights.shape == (512, 512) and np.all(np.isfinite(heights))   # the orange's map
    status = main(["fit", str(SCENES_DIR / "bump_quad.toml"), "--targets", targets[0],
                   "--param", "objects.0.bump", "--init", "targets", "--width", "16",
                   "--height", "16", "--no-progress", "-o", str(tmp_path / "quad")])
    err = capsys.readouterr().err
    assert status == 2 and "needs a diffuse object lit only by lights" in err, err
    assert len(err.strip().splitlines()) == 1, err
