"""Image files (EXR, PNG, JPEG), the sRGB transfer curve, and atomic file writes.

Conventions
-----------
* Arrays are float32 ``[H, W, C]``, row 0 = the top row of the file (the order every image
  format stores rows in, and the order Mitsuba's ``Bitmap`` and Dr.Jit textures use), with
  C = 1 (grey), 3 (RGB) or 4 (RGBA) as stored.
* EXR holds linear data and is read and written as stored (OpenEXR 3.x Python API:
  ``OpenEXR.File(path, separate_channels=True).channels()``, one ``Channel`` per name). It is
  written as **float32** (not half): half floats overflow to Inf above 65504, below the
  radiance of the procedural suns (:mod:`diffenv.procedural`), and lose 11 bits of the
  fitted maps' precision; ZIP compression keeps the files small enough.
* PNG and JPEG hold display-referred 8-bit (or 16-bit PNG) values. ``read_image(linear=True)``
  decodes them with the exact sRGB curve of IEC 61966-2-1:1999 (§5.2, the piecewise function
  below); ``linear=False`` returns the raw values scaled to [0, 1], which is what height maps
  and normal maps need (Mitsuba's ``bitmap`` calls this ``raw=true``). Alpha is never
  sRGB-decoded (it is coverage, not light).
* 8-bit output is tone mapped: multiply by 2^exposure, sRGB-encode (for linear data), clip to
  [0, 1], round to the nearest of 255 levels. NaN is written as 0, +Inf as 1.
* Every file is written to a temporary file in the destination folder and moved into place
  with ``os.replace`` (atomic on POSIX and Windows within one file system), so a reader never
  sees a partial file and a failed or interrupted write leaves the previous file, if any,
  untouched and no temporary file behind (a killed process, ``SIGKILL``, can leave a hidden
  ``.<name>.*.tmp`` file, never a partial ``<name>``).

Libraries: OpenEXR for EXR; Pillow (imageio's own PNG/JPEG back end) for 8-bit PNG/JPEG and
16-bit grey PNG; Mitsuba's ``Bitmap`` (libpng) for 16-bit colour PNG, which Pillow silently
truncates to 8 bits per channel.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from .errors import ImageError

__all__ = ["read_image", "write_image", "srgb_to_linear", "linear_to_srgb",
           "atomic_write", "atomic_path", "write_json_atomic", "write_figure", "IMAGE_FORMATS"]

#: File extensions read_image and write_image accept, by format.
IMAGE_FORMATS = {".exr": "exr", ".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg"}
_FORMATS_DOC = ", ".join(IMAGE_FORMATS)
_CHANNELS = (1, 3, 4)

# The process's umask, read once at import (reading it means setting it, so it is briefly
# 0o022 here): mkstemp creates files with mode 0600, and a finished file should get the
# permissions a plain open() would have given it.
_UMASK = os.umask(0o022)
os.umask(_UMASK)


# ------------------------------------------------------------------------------------------
#  sRGB transfer curve (IEC 61966-2-1:1999, §5.2 and §5.3)
# ------------------------------------------------------------------------------------------

def _float_array(x) -> np.ndarray:
    x = np.asarray(x)
    return x if np.issubdtype(x.dtype, np.floating) else x.astype(np.float64)


def srgb_to_linear(x) -> np.ndarray:
    """Decode sRGB-encoded values to linear light, exactly as IEC 61966-2-1 defines it.

    ``x / 12.92`` for ``x <= 0.04045``, else ``((x + 0.055) / 1.055) ** 2.4``. Values below 0
    follow the linear segment (no NaN); values above 1 follow the power segment.

    Args:
        x (array_like): encoded values, nominally in [0, 1].

    Returns:
        numpy.ndarray: linear values, float32 if ``x`` is float32, else float64.
    """
    x = _float_array(x)
    power = ((np.maximum(x, 0.04045) + 0.055) / 1.055) ** 2.4
    return np.where(x <= 0.04045, x / 12.92, power).astype(x.dtype, copy=False)


def linear_to_srgb(x) -> np.ndarray:
    """Encode linear light with the sRGB curve of IEC 61966-2-1 (the inverse of
    :func:`srgb_to_linear`).

    ``12.92 x`` for ``x <= 0.0031308``, else ``1.055 x ** (1 / 2.4) − 0.055``. No clipping:
    the caller clips (values above 1 stay above 1).

    Args:
        x (array_like): linear values.

    Returns:
        numpy.ndarray: encoded values, float32 if ``x`` is float32, else float64.
    """
    x = _float_array(x)
    power = 1.055 * np.maximum(x, 0.0031308) ** (1.0 / 2.4) - 0.055
    return np.where(x <= 0.0031308, 12.92 * x, power).astype(x.dtype, copy=False)


# ------------------------------------------------------------------------------------------
#  Atomic writes
# ------------------------------------------------------------------------------------------

@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path next to ``path``; move it onto ``path`` when the block succeeds.

    For writers that want a file name (OpenEXR, ``mi.Bitmap.write``, ``np.save``). The
    temporary name keeps ``path``'s extension, so writers that pick the format from the
    extension still work. If the block raises (including ``KeyboardInterrupt``), the temporary
    file is removed and ``path`` is left as it was.

    Args:
        path (str | os.PathLike): the destination file.

    Raises:
        FileNotFoundError: the destination folder does not exist.
    """
    path = Path(path)
    folder = path.parent
    if not folder.is_dir():
        raise FileNotFoundError(f"atomic write of '{path}': folder '{folder}' does not exist")
    handle, temp_name = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.",
                                         suffix=f".tmp{path.suffix}")
    os.close(handle)
    try:
        yield temp_name
        # Flush the data to disk before the rename, so a crash cannot leave an empty file
        # under the final name (the rename may reach the disk before the data otherwise).
        descriptor = os.open(temp_name, os.O_RDONLY)
        try:
            os.fsync(descriptor)
        finally:
            os.close(descriptor)
        os.chmod(temp_name, 0o666 & ~_UMASK)
        os.replace(temp_name, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.remove(temp_name)
        raise


@contextlib.contextmanager
def atomic_write(path, mode: str = "w", encoding: str | None = "utf-8", newline: str | None = None):
    """Open a temporary file next to ``path`` for writing; it replaces ``path`` on success.

    Usage::

        with atomic_write("loss.csv", newline="") as f:
            csv.writer(f).writerows(rows)

    Args:
        path (str | os.PathLike): the destination file.
        mode (str): ``"w"`` (text, default) or ``"wb"`` (binary).
        encoding (str | None): text encoding (ignored for binary modes).
        newline (str | None): as for :func:`open` (use ``""`` for the csv module).

    Raises:
        ValueError: ``mode`` is not a write mode. FileNotFoundError: the folder does not exist.
    """
    if mode not in ("w", "wb", "wt"):
        raise ValueError(f"atomic_write(): mode must be 'w', 'wt' or 'wb', got {mode!r}")
    binary = "b" in mode
    with atomic_path(path) as temp_name:
        with open(temp_name, mode, encoding=None if binary else encoding,
                  newline=None if binary else newline) as stream:
            yield stream


def _json_default(value):
    """Let numpy scalars and arrays (losses, shapes, parameters) go into JSON files."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"write_json_atomic(): cannot store an object of type "
                    f"{type(value).__name__} in JSON")


def write_json_atomic(path, obj, indent: int | None = 2) -> None:
    """Write ``obj`` as JSON (numpy scalars/arrays and paths allowed) atomically.

    The text is produced before any file is touched, so an object that cannot be stored
    leaves no file behind.

    Raises:
        TypeError: ``obj`` holds something JSON cannot store.
    """
    text = json.dumps(obj, indent=indent, default=_json_default) + "\n"
    with atomic_write(path) as stream:
        stream.write(text)


def write_figure(path, fig, dpi: int = 120) -> None:
    """Lay out a matplotlib figure, write it as PNG atomically, and close it (plots of the
    experiments, ``compare`` and ``fit``)."""
    import matplotlib.pyplot as plt
    fig.tight_layout()
    with atomic_path(path) as temp:
        fig.savefig(temp, dpi=dpi, format="png")
    plt.close(fig)


# ------------------------------------------------------------------------------------------
#  Reading
# ------------------------------------------------------------------------------------------

def _image_format(owner: str, path: Path) -> str:
    extension = path.suffix.lower()
    if extension not in IMAGE_FORMATS:
        raise ImageError(f"{owner}: unsupported image format '{path.suffix}' for '{path}'; "
                         f"allowed: {_FORMATS_DOC}")
    return IMAGE_FORMATS[extension]


def read_image(path, linear: bool = True) -> np.ndarray:
    """Read an image file into a float32 ``[H, W, C]`` array (C = 1, 3 or 4, as stored).

    Args:
        path (str | os.PathLike): an ``.exr``, ``.png``, ``.jpg`` or ``.jpeg`` file.
        linear (bool): for PNG/JPEG, decode sRGB to linear light (True, the default, for
            colour images) or return the raw stored values scaled to [0, 1] (False, for
            height and normal maps). EXR is always returned as stored (it is linear).

    Returns:
        numpy.ndarray: float32 ``[H, W, C]``. Grey+alpha files come back as RGBA (C = 4).

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ImageError: the extension is not supported, or the file is not a readable image of
            that format (corrupt, truncated, unsupported channel layout).
    """
    path = Path(path)
    owner = "read_image()"
    kind = _image_format(owner, path)
    if not path.exists():
        raise FileNotFoundError(f"{owner}: no such file: '{path}'")
    if not path.is_file():
        raise ImageError(f"{owner}: '{path}' is not a file")
    try:
        if kind == "exr":
            image = _read_exr(path)
        else:
            image = _read_display_referred(path, linear)
    except ImageError:
        raise
    except Exception as error:   # any decoder failure means a corrupt or unusual file
        raise ImageError(f"{owner}: cannot read '{path}' as {kind.upper()} "
                         f"({type(error).__name__}: {error}); allowed formats: "
                         f"{_FORMATS_DOC}") from error
    return np.ascontiguousarray(image, dtype=np.float32)


def _read_exr(path: Path) -> np.ndarray:
    import OpenEXR

    if not OpenEXR.isOpenExrFile(str(path)):
        raise ImageError(f"read_image(): '{path}' is not an OpenEXR file (bad magic number or "
                         f"truncated); allowed formats: {_FORMATS_DOC}")
    with OpenEXR.File(str(path), separate_channels=True) as exr:
        channels = {name: channel.pixels for name, channel in exr.channels().items()}
    names = set(channels)
    for layout in (("R", "G", "B", "A"), ("R", "G", "B"), ("Y", "Y", "Y", "A"), ("Y",)):
        if set(layout) == names:
            break
    else:
        if len(names) != 1:
            raise ImageError(f"read_image(): '{path}' has EXR channels {sorted(names)}; "
                             f"expected R,G,B[,A], Y[,A] or a single channel")
        layout = tuple(names)   # one channel of any name (a height or depth map)
    planes = [np.asarray(channels[name], dtype=np.float32) for name in layout]
    if any(plane.shape != planes[0].shape or plane.ndim != 2 for plane in planes):
        raise ImageError(f"read_image(): '{path}' has sub-sampled EXR channels "
                         f"{[plane.shape for plane in planes]}; only full-resolution "
                         f"channels are supported")
    return np.stack(planes, axis=-1)


def _png_bit_depth(path: Path) -> int:
    """The bit depth in a PNG's IHDR chunk (bytes 24: 8 magic, 4 length, 4 type, 8 size)."""
    with open(path, "rb") as stream:
        head = stream.read(25)
    if len(head) < 25 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise ImageError(f"read_image(): '{path}' is not a PNG file (bad signature or "
                         f"truncated); allowed formats: {_FORMATS_DOC}")
    return head[24]


def _read_display_referred(path: Path, linear: bool) -> np.ndarray:
    """PNG/JPEG → float [H, W, C]: raw integers scaled to [0, 1], sRGB-decoded if linear."""
    if path.suffix.lower() == ".png" and _png_bit_depth(path) == 16:
        import mitsuba as mi
        values = np.array(mi.Bitmap(str(path)))   # raw uint16, no conversion
    else:
        from PIL import Image
        with Image.open(path) as picture:
            picture.load()
            if picture.mode == "1":   # 1-bit grey: stays grey (C = 1)
                picture = picture.convert("L")
            if picture.mode in ("P", "PA", "CMYK", "YCbCr", "LAB", "HSV"):
                has_alpha = "A" in picture.mode or "transparency" in picture.info
                picture = picture.convert("RGBA" if has_alpha else "RGB")
            if picture.mode == "LA":
                picture = picture.convert("RGBA")
            values = np.array(picture)
    if values.dtype == np.uint8:
        levels = 255
    elif values.dtype == np.uint16:
        levels = 65535
    else:
        raise ImageError(f"read_image(): '{path}' holds {values.dtype} samples; expected 8- or "
                         f"16-bit integers")
    if values.ndim == 2:
        values = values[:, :, None]
    if values.shape[-1] == 2:   # grey + alpha (16-bit) → RGBA, as for 8 bits
        values = np.concatenate([values[..., :1]] * 3 + [values[..., 1:]], axis=-1)
    if values.shape[-1] not in _CHANNELS:
        raise ImageError(f"read_image(): '{path}' has {values.shape[-1]} channels; expected "
                         f"{_CHANNELS}")
    if not linear:
        return values.astype(np.float32) / np.float32(levels)
    # A look-up table decodes every possible code exactly (and fast).
    table = srgb_to_linear(np.arange(levels + 1, dtype=np.float64) / levels).astype(np.float32)
    image = table[values]
    if image.shape[-1] == 4:
        image[..., 3] = values[..., 3] / np.float32(levels)   # alpha is not sRGB-encoded
    return image


# ------------------------------------------------------------------------------------------
#  Writing
# ------------------------------------------------------------------------------------------

def _as_image_array(owner: str, image) -> np.ndarray:
    """numpy or mi.TensorXf, [H, W] or [H, W, C] with C in (1, 3, 4) → float32 [H, W, C]."""
    if type(image).__module__.startswith(("drjit", "mitsuba")):
        if not hasattr(image, "shape") or not hasattr(image, "array"):
            raise ImageError(f"{owner}: image must be a numpy array or mi.TensorXf [H, W, C], "
                             f"got {type(image).__name__}")
        image = np.array(image)
    array = np.asarray(image)
    if not np.issubdtype(array.dtype, np.floating):
        raise ImageError(f"{owner}: image must hold floats (linear values), got dtype "
                         f"{array.dtype}")
    if array.ndim == 2:
        array = array[:, :, None]
    if array.ndim != 3 or array.shape[-1] not in _CHANNELS or 0 in array.shape:
        raise ImageError(f"{owner}: image must have shape [H, W] or [H, W, C] with C in "
                         f"{_CHANNELS} and H, W > 0, got shape {list(np.shape(image))}")
    return array.astype(np.float32, copy=False)


def write_image(path, image, srgb: bool | None = None, exposure: float = 0.0) -> None:
    """Write an image atomically; the format follows the extension.

    Args:
        path (str | os.PathLike): ``.exr``, ``.png``, ``.jpg`` or ``.jpeg``; the folder must
            exist.
        image (numpy.ndarray | mi.TensorXf): float ``[H, W]`` or ``[H, W, C]``, C in (1, 3, 4),
            linear values (or raw values with ``srgb=False``).
        srgb (bool | None): for PNG/JPEG, sRGB-encode the data (True; the default ``None``
            means True) or store it as is (False: height maps, normal maps, data already
            encoded). Must be None or False for EXR, which is linear by definition.
        exposure (float): the data is multiplied by ``2 ** exposure`` first (all formats;
            alpha excluded).

    PNG and JPEG get 8 bits per channel; JPEG has no alpha (C = 4 is refused) and is written
    at quality 95 without chroma subsampling. EXR is float32, ZIP-compressed, channels Y, RGB or RGBA.

    Raises:
        ImageError: unsupported extension, wrong shape or dtype, ``srgb=True`` for EXR,
            RGBA for JPEG. FileNotFoundError: the folder does not exist.
        ValueError: ``exposure`` is not a finite number.
    """
    owner = "write_image()"
    path = Path(path)
    kind = _image_format(owner, path)
    array = _as_image_array(owner, image)
    if isinstance(exposure, bool) or not isinstance(exposure, (int, float, np.floating)) or \
            not np.isfinite(exposure):
        raise ValueError(f"{owner}: exposure must be a finite number of stops, got {exposure!r}")
    if kind == "exr" and srgb:
        raise ImageError(f"{owner}: srgb=True is meaningless for EXR '{path}' (EXR stores "
                         f"linear values); leave srgb=None")
    if kind == "jpeg" and array.shape[-1] == 4:
        raise ImageError(f"{owner}: JPEG has no alpha channel; got shape {list(array.shape)} "
                         f"for '{path}' (drop alpha or write .png)")
    colour = slice(0, 3) if array.shape[-1] == 4 else slice(None)
    if exposure != 0.0:
        array = array.copy()
        array[..., colour] *= np.float32(2.0 ** exposure)

    if kind == "exr":
        with atomic_path(path) as temp_name:
            _write_exr(temp_name, array)
        return

    encoded = array.copy()
    if srgb is None or srgb:
        encoded[..., colour] = linear_to_srgb(encoded[..., colour])
    # NaN → 0 and ±Inf → the clip limits: a defined result instead of an undefined cast.
    encoded = np.nan_to_num(encoded, nan=0.0, posinf=1.0, neginf=0.0)
    codes = np.rint(np.clip(encoded, 0.0, 1.0) * 255.0).astype(np.uint8)
    from PIL import Image
    picture = Image.fromarray(codes[..., 0] if codes.shape[-1] == 1 else codes)
    with atomic_write(path, "wb") as stream:
        if kind == "png":
            picture.save(stream, format="PNG")
        else:
            # 4:4:4 (no chroma subsampling): renders have sharp colour edges (reflections).
            picture.save(stream, format="JPEG", quality=95, subsampling=0)


def _write_exr(file_name: str, array: np.ndarray) -> None:
    import OpenEXR

    names = {1: ("Y",), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}[array.shape[-1]]
    channels = {name: np.ascontiguousarray(array[..., i]) for i, name in enumerate(names)}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, channels) as exr:
        exr.write(file_name)
