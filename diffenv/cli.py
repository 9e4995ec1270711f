"""The ``diffenv`` command line: ``diffenv render``, ``compare``, ``fit`` and ``demo``.

``diffenv render SCENE -o OUT.exr|OUT.png [--spp N] [--camera I] [--backend llvm|cuda]
[--light-angle DEG] [--exposure EV] [--seed S] [--width W] [--height H]`` renders one camera of
a scene file with :func:`diffenv.render.render` and writes it atomically (EXR: linear float;
PNG/JPEG: exposure-scaled, sRGB-encoded, clipped). ``diffenv compare SCENE`` measures error
against run time of diffenv and Mitsuba's path tracer (:mod:`diffenv.compare`); ``diffenv fit``
fits maps to target images (:mod:`diffenv.fit`). ``diffenv demo -o DIR`` renders the seed
scenes into DIR and compares the room scene with Mitsuba, with markdown tables of the results.

Bad input (missing file, malformed TOML, unknown key, spp = 0, unknown backend, unsupported
output format) prints one ``diffenv: error: ...`` line on stderr and exits with status 2,
without a traceback and without writing any output file. Progress and timings go to stderr.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

__all__ = ["main", "demo", "build_parser", "DEMO_SCENES", "SCENES_DIR"]

#: The seed scenes shipped with the repository (resolved from this file, not the cwd).
SCENES_DIR = Path(__file__).resolve().parent.parent / "scenes"
#: Scenes the demo renders, and the one it compares with Mitsuba's path tracer.
DEMO_SCENES = ("room_cube", "mirror_sphere", "glass_sphere", "orange")
COMPARE_SCENE = "room_cube"
OUTPUT_FORMATS = (".exr", ".png", ".jpg", ".jpeg")
EXIT_USAGE = 2


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):       # argparse's own errors: same format, same status
        self.print_usage(sys.stderr)
        raise CliError(message)


def _integer_at_least(minimum: int):
    """An argparse type: an integer >= ``minimum`` (the message names the bound)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text!r}")
        return value
    return parse


_positive_int = _integer_at_least(1)
_non_negative_int = _integer_at_least(0)


def _finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="diffenv", description="Differentiable environment-map rendering.")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    commands.required = True

    render = commands.add_parser("render", help="render a scene file to EXR or PNG")
    render.add_argument("scene", help="scene file (.toml)")
    render.add_argument("-o", "--output", required=True,
                        help=f"output image ({', '.join(OUTPUT_FORMATS)})")
    render.add_argument("--spp", type=_positive_int, default=1, help="samples per pixel (1)")
    render.add_argument("--camera", type=_non_negative_int, default=0, help="camera index (0)")
    render.add_argument("--seed", type=_non_negative_int, default=0, help="sample seed (0)")
    render.add_argument("--backend", choices=("llvm", "cuda"), default=None,
                        help="Dr.Jit backend (default: CUDA with a GPU, else LLVM)")
    render.add_argument("--light-angle", type=_finite_float, default=None, metavar="DEG",
                        help="rotate every light about the world y axis by DEG degrees")
    render.add_argument("--exposure", type=_finite_float, default=0.0, metavar="EV",
                        help="scale by 2**EV before writing (PNG/JPEG tone mapping)")
    render.add_argument("--width", type=_positive_int, default=None,
                        help="override the camera's width in pixels")
    render.add_argument("--height", type=_positive_int, default=None,
                        help="override the camera's height in pixels")

    demo_cmd = commands.add_parser(
        "demo", help="render the seed scenes and compare the room scene with Mitsuba")
    demo_cmd.add_argument("-o", "--output", required=True, help="output folder (created)")
    demo_cmd.add_argument("--spp", type=_positive_int, default=16, help="samples per pixel (16)")
    demo_cmd.add_argument("--backend", choices=("llvm", "cuda"), default=None)
    demo_cmd.add_argument("--no-compare", dest="compare", action="store_false",
                          help="skip the comparison with Mitsuba's path tracer")

    from .compare import add_subparser as add_compare_subparser
    from .fit import add_fit_subparser
    add_compare_subparser(commands)
    add_fit_subparser(commands)
    return parser


def _output_path(path: str) -> Path:
    output = Path(path)
    if output.suffix.lower() not in OUTPUT_FORMATS:
        raise CliError(f"output {path!r}: unsupported extension {output.suffix or '(none)'!r}; "
                       f"allowed: {', '.join(OUTPUT_FORMATS)}")
    folder = output.parent if str(output.parent) else Path(".")
    if not folder.is_dir():
        raise CliError(f"output {path!r}: folder {str(folder)!r} does not exist")
    return output


def _set_backend(name: str | None) -> None:
    import diffenv
    if name is not None:
        diffenv.set_backend(name)


def _load(scene_path: str, width: int | None = None, height: int | None = None):
    from .scene import load_scene
    if not os.path.isfile(scene_path):
        raise CliError(f"scene file {scene_path!r} not found")
    scene = load_scene(scene_path)
    for camera in scene.cameras:
        camera.width = width or camera.width
        camera.height = height or camera.height
    return scene


def _write(output: Path, image, exposure: float) -> None:
    from .io import write_image
    write_image(output, image, exposure=exposure)


def _render_command(args) -> int:
    import numpy as np

    from .render import render

    output = _output_path(args.output)
    _set_backend(args.backend)
    scene = _load(args.scene, args.width, args.height)
    view = scene.camera(args.camera)
    print(f"diffenv: rendering {args.scene} (camera {args.camera}, {view.width}x{view.height}, "
          f"{args.spp} spp) ...", file=sys.stderr, flush=True)
    start = time.perf_counter()
    image = np.array(render(scene, spp=args.spp, seed=args.seed, camera=args.camera,
                            light_angle=args.light_angle))
    seconds = time.perf_counter() - start
    _write(output, image, args.exposure)
    print(f"diffenv: wrote {output} in {seconds:.2f} s", file=sys.stderr, flush=True)
    return 0


def demo(out_dir, spp: int = 16, scenes=DEMO_SCENES, compare_scene: str | None = COMPARE_SCENE
         ) -> list[dict]:
    """Render the seed ``scenes`` to ``out_dir/<name>.png`` and ``.exr``, compare
    ``compare_scene`` with Mitsuba's path tracer (:func:`diffenv.compare.compare`, outputs in
    ``out_dir/compare_<name>/``), and write ``out_dir/demo.md``: render times (first call, with
    compilation) and the comparison's error-against-time table.

    Returns:
        list[dict]: one row per scene: ``scene``, ``width``, ``height``, ``spp``, ``seconds``,
        ``png``, ``exr``.
    """
    import numpy as np

    from .io import atomic_write, write_image
    from .render import render

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in scenes:
        scene = _load(str(SCENES_DIR / f"{name}.toml"))
        view = scene.camera(0)
        start = time.perf_counter()
        image = np.array(render(scene, spp=spp))
        seconds = time.perf_counter() - start
        png, exr = out_dir / f"{name}.png", out_dir / f"{name}.exr"
        write_image(png, image)
        write_image(exr, image)
        rows.append({"scene": name, "width": view.width, "height": view.height, "spp": spp,
                     "seconds": seconds, "png": png.name, "exr": exr.name})
        print(f"diffenv demo: {name} in {seconds:.2f} s", file=sys.stderr, flush=True)
    lines = ["| scene | size | spp | render time (s, incl. compilation) | images |",
             "|---|---|---|---|---|"]
    lines += [f"| {r['scene']} | {r['width']}x{r['height']} | {r['spp']} | {r['seconds']:.2f} "
              f"| [{r['png']}]({r['png']}), [{r['exr']}]({r['exr']}) |" for r in rows]
    text = "# diffenv demo\n\n" + "\n".join(lines) + "\n"
    if compare_scene is not None:
        from .compare import compare, markdown_table
        print(f"diffenv demo: comparing {compare_scene} with Mitsuba's path tracer ...",
              file=sys.stderr, flush=True)
        result = compare(_load(str(SCENES_DIR / f"{compare_scene}.toml")),
                         out_dir / f"compare_{compare_scene}", name=compare_scene, progress=True)
        table = markdown_table(result)
        print(table, file=sys.stderr, flush=True)
        text += (f"\n## {compare_scene}: error against run time, diffenv vs Mitsuba `path`\n\n"
                 f"Plot, CSV and error images: [compare_{compare_scene}/]"
                 f"(compare_{compare_scene}/)\n\n{table}\n")
    with atomic_write(out_dir / "demo.md") as stream:
        stream.write(text)
    return rows


def main(argv=None) -> int:
    """Entry point of ``diffenv`` / ``python -m diffenv``; returns the exit status."""
    from .errors import BackendError, ImageError, SceneError

    try:
        args = build_parser().parse_args(argv)
        if args.command == "render":
            return _render_command(args)
        if args.command == "compare":
            return args.func(args)
        if args.command == "fit":
            return args.handler(args)
        _set_backend(args.backend)
        demo(args.output, spp=args.spp, compare_scene=COMPARE_SCENE if args.compare else None)
        return 0
    except CliError as error:
        print(f"diffenv: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except (SceneError, ImageError, BackendError, OSError, ValueError, TypeError) as error:
        print(f"diffenv: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except SystemExit as exit_:       # --help
        return int(exit_.code or 0)
