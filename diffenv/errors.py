"""Exception types raised by diffenv (all subclasses of the built-in type a caller expects)."""

from ._backend import BackendError

__all__ = ["BackendError", "SceneError", "ImageError"]


class SceneError(ValueError):
    """A scene file or scene description is malformed (unknown key, wrong type, bad value)."""


class ImageError(ValueError):
    """An image file cannot be read or written, or has the wrong shape or channel count."""
