# SPDX-License-Identifier: GPL-3.0-or-later
"""A small PNG reader (stdlib zlib + numpy), enough for the command line to read a photo without Blender.

Supports every PNG colour type (grey, grey + alpha, RGB, RGBA, palette with an optional tRNS chunk), bit
depths 1, 2, 4, 8 and 16, all five row filters (None, Sub, Up, Average, Paeth; PNG spec 9.2), and both
interlace methods (none and Adam7). Ancillary chunks other than tRNS (gamma, colour profiles, text) are
skipped: the pixels are returned as stored. CRCs are checked.

:func:`read_png` returns the pixels as stored; :func:`read_png_gray` returns the float32 grey image in 0..1
that the line detector takes (Rec. 709 luminance of the stored values, alpha ignored).
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

__all__ = ["PNGError", "read_png", "read_png_gray"]

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# colour type -> samples per pixel (PNG spec 11.2.2)
_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}
_DEPTHS = {0: (1, 2, 4, 8, 16), 2: (8, 16), 3: (1, 2, 4, 8), 4: (8, 16), 6: (8, 16)}
# Adam7 passes: (x start, y start, x step, y step)
_ADAM7 = ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2), (0, 1, 1, 2))
_MAX_PIXELS = 1 << 28  # 268 Mpx: a guard against a corrupt header asking for terabytes


class PNGError(ValueError):
    """The file is not a PNG this reader can decode; the message says why, as a sentence."""


def _chunks(data: bytes, name: str):
    if data[:8] != _SIGNATURE:
        raise PNGError(f"{name} is not a PNG file (its first bytes are not the PNG signature).")
    pos = 8
    while True:
        if pos + 8 > len(data):
            raise PNGError(f"{name} is truncated (it ends before its IEND chunk).")
        length, ctype = struct.unpack(">I4s", data[pos : pos + 8])
        end = pos + 12 + length
        if end > len(data):
            raise PNGError(f"{name} is truncated (a {ctype.decode('latin-1')!r} chunk runs past the end).")
        body = data[pos + 8 : pos + 8 + length]
        (crc,) = struct.unpack(">I", data[pos + 8 + length : end])
        if zlib.crc32(ctype + body) & 0xFFFFFFFF != crc:
            raise PNGError(f"{name} is damaged (the CRC of a {ctype.decode('latin-1')!r} chunk is wrong).")
        yield ctype, body
        if ctype == b"IEND":
            return
        pos = end


def _unfilter(raw: np.ndarray, height: int, stride: int, bpp: int, name: str) -> np.ndarray:
    """Undo the row filters (PNG spec 9.2). raw: the inflated bytes of one (sub-)image, height rows of
    1 + stride bytes. bpp: bytes per complete pixel, at least 1. Returns (height, stride) uint8."""
    rows = raw.reshape(height, stride + 1)
    ftypes = rows[:, 0]
    if np.any(ftypes > 4):
        raise PNGError(f"{name} is damaged (a row has an unknown filter type {int(ftypes.max())}).")
    data = rows[:, 1:]
    if not np.any(ftypes >= 3):
        # None, Sub and Up only: Sub is a running sum modulo 256 along each byte lane of a row, Up a running
        # sum down the columns, so each row is two vector operations.
        out = np.empty((height, stride), dtype=np.uint8)
        prev = np.zeros(stride, dtype=np.uint8)
        for y in range(height):
            ft = ftypes[y]
            if ft == 1:
                cur = np.cumsum(data[y].reshape(-1, bpp), axis=0, dtype=np.uint8).reshape(-1)
            elif ft == 2:
                cur = data[y] + prev
            else:
                cur = data[y]
            out[y] = cur
            prev = out[y]
        return out
    # Average and Paeth predict a byte from its left (a), upper (b) and upper-left (c) neighbours, so pixel
    # (y, x) depends only on pixels whose x + y is smaller: sweep the anti-diagonals x + y = k, each one
    # vectorised over all rows (each row with its own filter type). H + W steps instead of H * W.
    wp = stride // bpp  # bytes per row is a whole number of pixels (bit depths below 8 have bpp = 1)
    F = data.reshape(height, wp, bpp).astype(np.int16)
    O = np.zeros((height + 1, wp + 1, bpp), dtype=np.int16)  # a zero row on top and a zero column on the left
    ft_all = ftypes.astype(np.int16)
    for k in range(height + wp - 1):
        y0, y1 = max(0, k - wp + 1), min(height - 1, k)
        ys = np.arange(y0, y1 + 1)
        xs = k - ys
        a = O[ys + 1, xs]
        b = O[ys, xs + 1]
        c = O[ys, xs]
        ft = ft_all[ys][:, None]
        p = a + b - c
        pa, pb, pc = np.abs(p - a), np.abs(p - b), np.abs(p - c)
        paeth = np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c))
        pred = np.where(
            ft == 4, paeth, np.where(ft == 3, (a + b) >> 1, np.where(ft == 2, b, np.where(ft == 1, a, 0)))
        )
        O[ys + 1, xs + 1] = (F[ys, xs] + pred) & 0xFF
    return O[1:, 1:].reshape(height, stride).astype(np.uint8)


def _samples(rows: np.ndarray, width: int, depth: int, channels: int) -> np.ndarray:
    """Unfiltered rows (h, stride) -> samples (h, width, channels) as uint8 or uint16 (big-endian source)."""
    h = rows.shape[0]
    if depth == 16:
        return (
            rows.view(">u2")
            .reshape(h, -1)[:, : width * channels]
            .reshape(h, width, channels)
            .astype(np.uint16)
        )
    if depth == 8:
        return rows[:, : width * channels].reshape(h, width, channels)
    bits = np.unpackbits(rows, axis=1)[:, : width * depth].reshape(h, width, depth)
    weights = (1 << np.arange(depth - 1, -1, -1)).astype(np.uint8)
    return (bits * weights).sum(axis=2, dtype=np.uint8).reshape(h, width, 1)


def _read_bytes(path_or_bytes, name):
    if isinstance(path_or_bytes, (bytes, bytearray, memoryview)):
        return bytes(path_or_bytes), name or "the PNG data"
    name = name or str(path_or_bytes)
    try:
        with open(path_or_bytes, "rb") as fh:
            return fh.read(), name
    except FileNotFoundError as err:
        raise PNGError(f"cannot read {name}: no such file.") from err
    except IsADirectoryError as err:
        raise PNGError(f"cannot read {name}: it is a directory; give the path of a PNG file.") from err
    except OSError as err:
        raise PNGError(f"cannot read {name}: {err.strerror or err}.") from err


def _parse_chunks(data, name):
    """(IHDR fields, palette (n, 3) or None, tRNS bytes or None, joined IDAT bytes)."""
    header = palette = trns = None
    idat = []
    for ctype, body in _chunks(data, name):
        if ctype == b"IHDR":
            if len(body) != 13:
                raise PNGError(f"{name} is damaged (its IHDR chunk has the wrong size).")
            header = struct.unpack(">IIBBBBB", body)
        elif ctype == b"PLTE":
            if len(body) % 3 or not body:
                raise PNGError(f"{name} is damaged (its palette size is not a multiple of 3).")
            palette = np.frombuffer(body, dtype=np.uint8).reshape(-1, 3)
        elif ctype == b"tRNS":
            trns = body
        elif ctype == b"IDAT":
            idat.append(body)
        elif ctype == b"IEND":
            break
        elif header is None:
            raise PNGError(f"{name} is damaged (its first chunk is not IHDR).")
        elif not (ctype[0] & 0x20):  # an unknown critical chunk (upper-case first letter)
            raise PNGError(
                f"{name} has a critical chunk {ctype.decode('latin-1')!r} this reader does not know."
            )
    if header is None:
        raise PNGError(f"{name} is damaged (it has no IHDR chunk).")
    width, height, depth, ctype_, comp, filt, interlace = header
    if ctype_ not in _CHANNELS or depth not in _DEPTHS[ctype_]:
        raise PNGError(f"{name} has an invalid colour type {ctype_} with bit depth {depth}.")
    if comp != 0 or filt != 0 or interlace not in (0, 1):
        raise PNGError(f"{name} uses an unknown compression, filter or interlace method.")
    if width == 0 or height == 0 or width * height > _MAX_PIXELS:
        raise PNGError(f"{name} has an unusable image size {width} x {height}.")
    if ctype_ == 3 and palette is None:
        raise PNGError(f"{name} is a palette image without a palette (PLTE chunk).")
    if not idat:
        raise PNGError(f"{name} has no image data (IDAT chunk).")
    return header, palette, trns, b"".join(idat)


def _decode(raw, header, name):
    """Inflated image data -> samples (H, W, C), interlaced or not."""
    width, height, depth, ctype_, _, _, interlace = header
    channels = _CHANNELS[ctype_]
    bits = depth * channels
    bpp = max(1, bits // 8)

    def stride_of(w):
        return (w * bits + 7) // 8

    if interlace == 0:
        need = height * (stride_of(width) + 1)
        if raw.size < need:
            raise PNGError(f"{name} is truncated (its image data is shorter than {width} x {height} pixels).")
        rows = _unfilter(raw[:need], height, stride_of(width), bpp, name)
        return _samples(rows, width, depth, channels)
    samples = np.zeros((height, width, channels), dtype=np.uint16 if depth == 16 else np.uint8)
    pos = 0
    for x0, y0, dx, dy in _ADAM7:
        pw = (width - x0 + dx - 1) // dx if width > x0 else 0
        ph = (height - y0 + dy - 1) // dy if height > y0 else 0
        if pw == 0 or ph == 0:
            continue
        need = ph * (stride_of(pw) + 1)
        if raw.size < pos + need:
            raise PNGError(f"{name} is truncated (its interlaced image data ends early).")
        rows = _unfilter(raw[pos : pos + need], ph, stride_of(pw), bpp, name)
        samples[y0::dy, x0::dx] = _samples(rows, pw, depth, channels)
        pos += need
    return samples


def read_png(path_or_bytes, name: str | None = None) -> dict:
    """Decode a PNG file.

    Args:
        path_or_bytes: a file path or the file's bytes.
        name: how to call the file in error messages (default: the path, or "the PNG data").
    Returns:
        {"pixels": (H, W, C) uint8 (bit depths 1-8; palette images expanded to RGB, or RGBA with tRNS) or
        uint16 (16-bit), "max_value": 2**depth - 1 (255 for palette), "channels": "L" | "LA" | "RGB" |
        "RGBA", "bit_depth": depth, "interlaced": bool}. Row 0 is the top of the image.
    Raises:
        PNGError: the file is unreadable, not a PNG, damaged, or uses a feature outside the PNG standard.
    """
    data, name = _read_bytes(path_or_bytes, name)
    header, palette, trns, compressed = _parse_chunks(data, name)
    try:
        raw = np.frombuffer(zlib.decompress(compressed), dtype=np.uint8)
    except zlib.error as err:
        raise PNGError(f"{name} is damaged (its image data does not decompress: {err}).") from err
    samples = _decode(raw, header, name)
    depth, ctype_, interlace = header[2], header[3], header[6]
    max_value = (1 << depth) - 1
    mode = {0: "L", 2: "RGB", 3: "RGB", 4: "LA", 6: "RGBA"}[ctype_]
    if ctype_ == 3:
        idx = samples[..., 0]
        if int(idx.max()) >= len(palette):
            raise PNGError(f"{name} is damaged (a pixel refers past the end of its palette).")
        px = palette[idx]
        if trns is not None:
            alpha = np.full(len(palette), 255, dtype=np.uint8)
            t = np.frombuffer(trns, dtype=np.uint8)[: len(palette)]
            alpha[: len(t)] = t
            px = np.concatenate([px, alpha[idx][..., None]], axis=2)
            mode = "RGBA"
        samples, max_value = px, 255
    return {
        "pixels": samples,
        "max_value": max_value,
        "channels": mode,
        "bit_depth": depth,
        "interlaced": bool(interlace),
    }


def read_png_gray(path_or_bytes, name: str | None = None) -> np.ndarray:
    """The PNG as a float32 (H, W) grey image in 0..1, row 0 at the top.

    Colour is reduced with the Rec. 709 luminance weights (0.2126, 0.7152, 0.0722) applied to the stored
    values (no gamma decoding: straight edges are found in any monotone encoding); alpha is ignored.
    Raises PNGError as :func:`read_png`.
    """
    img = read_png(path_or_bytes, name)
    px = img["pixels"].astype(np.float32) / np.float32(img["max_value"])
    if img["channels"] in ("RGB", "RGBA"):
        w = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
        return np.ascontiguousarray(px[..., :3] @ w)
    return np.ascontiguousarray(px[..., 0])
