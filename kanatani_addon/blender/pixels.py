# SPDX-License-Identifier: GPL-3.0-or-later
"""The pixels of a Blender image as a numpy grey image, read once and cached until the image changes.

``grey_pixels(image)`` returns an (H, W) float32 array in the project's pixel convention (row 0 at the top,
the centre of pixel (i, j) at (j + 0.5, i + 0.5)), the Rec. 709 luminance of the RGB channels; Blender keeps
rows bottom-up, so they are flipped. Byte images give their stored (display-encoded) values in 0..1, float
images their linear values; the edge localisation in nvector/edges.py is symmetric, so either works.

The result is cached, keyed on everything cheap that changes when the pixels can (the datablock, its size,
source, colour space, ``is_dirty`` ...; why: docs/design-blender.md). Call :func:`invalidate` after
changing an image's pixels from Python without marking it dirty; loading a .blend empties the cache. At most
``MAX_CACHED`` images are kept (least recently used).
"""

from collections import OrderedDict

import bpy
import numpy as np

from ..nvector.errors import CalibrationError

MAX_CACHED = 3
_LUMA = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
_cache: "OrderedDict[tuple, np.ndarray]" = OrderedDict()


def _key(image):
    packed = image.packed_file
    cs = image.colorspace_settings
    return (
        image.as_pointer(),
        image.name_full,
        tuple(image.size),
        image.channels,
        image.is_float,
        image.source,
        image.filepath_raw,
        packed.size if packed is not None else -1,
        cs.name,
        image.alpha_mode,
        image.frame_duration if image.source in {"SEQUENCE", "MOVIE"} else 0,
    )


def read_pixels(image) -> np.ndarray:
    """(H, W, C) float32 pixels of a Blender image, row 0 at the top. Raises CalibrationError."""
    width, height = (int(v) for v in image.size)
    channels = int(image.channels)
    if width <= 0 or height <= 0 or channels <= 0:
        raise CalibrationError(
            f"The image '{image.name}' has no pixels loaded (is the file missing?); reload or relink it."
        )
    buf = np.empty(width * height * channels, dtype=np.float32)
    try:
        image.pixels.foreach_get(buf)
    except (RuntimeError, TypeError, ValueError) as err:
        raise CalibrationError(
            f"The pixels of '{image.name}' cannot be read ({err}); reload the image."
        ) from None
    return buf.reshape(height, width, channels)[::-1]


def grey_from_rgba(pixels: np.ndarray) -> np.ndarray:
    """(H, W) float32 Rec. 709 luminance of (H, W, C) pixels (C = 1..4; alpha is ignored)."""
    channels = pixels.shape[2]
    if channels >= 3:
        grey = pixels[..., :3] @ _LUMA
    else:
        grey = pixels[..., 0]
    grey = np.ascontiguousarray(grey, dtype=np.float32)
    if not np.all(np.isfinite(grey)):
        grey = np.nan_to_num(grey, nan=0.0, posinf=0.0, neginf=0.0)
    return grey


def grey_pixels(image) -> np.ndarray:
    """(H, W) float32 grey pixels of a Blender image (project convention), cached; do not modify the array.

    Raises CalibrationError when the image has no pixels.
    """
    key = _key(image)
    if not image.is_dirty:
        cached = _cache.get(key)
        if cached is not None:
            _cache.move_to_end(key)
            return cached
    grey = grey_from_rgba(read_pixels(image))
    grey.setflags(write=False)
    # One entry per datablock: drop stale versions of this image.
    for old in [k for k in _cache if k[0] == key[0]]:
        del _cache[old]
    if not image.is_dirty:
        _cache[key] = grey
        while len(_cache) > MAX_CACHED:
            _cache.popitem(last=False)
    return grey


def invalidate(image=None):
    """Forget the cached pixels of one image (or of all images)."""
    if image is None:
        _cache.clear()
        return
    pointer = image.as_pointer()
    for old in [k for k in _cache if k[0] == pointer]:
        del _cache[old]


def cached_count() -> int:
    return len(_cache)


@bpy.app.handlers.persistent
def _on_load(*_args):
    _cache.clear()


def register():
    if _on_load not in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.append(_on_load)


def unregister():
    if _on_load in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_on_load)
    _cache.clear()
