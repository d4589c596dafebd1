# SPDX-License-Identifier: GPL-3.0-or-later
"""The stdlib PNG reader against Pillow: every colour type and depth Pillow writes, every row filter
and Adam7 interlacing (written here by a small encoder, cross-checked with Pillow's decoder), damaged files.
"""

import io
import struct
import zlib

import numpy as np
import pytest

from kanatani_addon.io.png import PNGError, read_png, read_png_gray

Image = pytest.importorskip("PIL.Image")

RNG = np.random.default_rng(12)


def _pillow_png(img, **kw):
    buf = io.BytesIO()
    img.save(buf, format="PNG", **kw)
    return buf.getvalue()


def _smooth(h, w, c, top):
    """A gradient plus noise: smooth, so that Pillow's adaptive filtering uses Sub, Up, Average and Paeth."""
    y, x = np.mgrid[0:h, 0:w]
    base = (x * 3 + y * 5)[..., None] + np.arange(c)[None, None, :] * 40
    return ((base + RNG.integers(0, 6, size=(h, w, c))) % (top + 1)).astype(
        np.uint16 if top > 255 else np.uint8
    )


@pytest.mark.parametrize("mode,c", [("L", 1), ("LA", 2), ("RGB", 3), ("RGBA", 4)])
def test_pillow_8bit_modes(mode, c):
    a = _smooth(37, 53, c, 255)
    img = Image.fromarray(a[..., 0] if c == 1 else a, mode)
    out = read_png(_pillow_png(img))
    assert out["channels"] == mode and out["bit_depth"] == 8 and out["max_value"] == 255
    np.testing.assert_array_equal(out["pixels"], a.reshape(37, 53, c))


def test_pillow_16bit_gray():
    a = (_smooth(29, 41, 1, 65535)[..., 0].astype(np.int64) * 97 % 65536).astype(np.uint16)
    img = Image.fromarray(a.astype(np.uint16))
    out = read_png(_pillow_png(img))
    assert out["bit_depth"] == 16 and out["max_value"] == 65535 and out["pixels"].dtype == np.uint16
    np.testing.assert_array_equal(out["pixels"][..., 0], a)
    g = read_png_gray(_pillow_png(img))
    assert g.dtype == np.float32 and g.shape == (29, 41)
    np.testing.assert_allclose(g, a / 65535.0, atol=1e-7)


@pytest.mark.parametrize("transparency", [False, True])
def test_pillow_palette(transparency):
    pal = RNG.integers(0, 256, size=(16, 3)).astype(np.uint8)
    idx = RNG.integers(0, 16, size=(23, 31)).astype(np.uint8)
    img = Image.fromarray(idx, "P")
    img.putpalette(pal.ravel().tolist())
    kw = {"transparency": 5} if transparency else {}
    out = read_png(_pillow_png(img, **kw))
    ref = np.asarray(
        Image.open(io.BytesIO(_pillow_png(img, **kw))).convert("RGBA" if transparency else "RGB")
    )
    np.testing.assert_array_equal(out["pixels"], ref)
    assert out["channels"] == ("RGBA" if transparency else "RGB")


def test_pillow_one_bit():
    a = RNG.integers(0, 2, size=(19, 27)).astype(bool)
    out = read_png(_pillow_png(Image.fromarray(a)))
    assert out["bit_depth"] == 1 and out["max_value"] == 1
    np.testing.assert_array_equal(out["pixels"][..., 0], a.astype(np.uint8))


def test_gray_is_rec709_luminance():
    a = _smooth(11, 13, 3, 255)
    g = read_png_gray(_pillow_png(Image.fromarray(a, "RGB")))
    ref = (a.astype(np.float64) / 255) @ np.array([0.2126, 0.7152, 0.0722])
    np.testing.assert_allclose(g, ref, atol=1e-6)


# ------------------------------------------------------------------ a small encoder: explicit filters, Adam7
def _chunk(t, body):
    return struct.pack(">I", len(body)) + t + body + struct.pack(">I", zlib.crc32(t + body) & 0xFFFFFFFF)


def _filter_rows(rows, bpp, ftypes):
    """Forward PNG filters (spec 9.2), row by row, in plain Python integers."""
    out = []
    prev = [0] * len(rows[0])
    for r, ft in zip(rows, ftypes, strict=True):
        enc = []
        for i, v in enumerate(r):
            a = r[i - bpp] if i >= bpp else 0
            b = prev[i]
            c = prev[i - bpp] if i >= bpp else 0
            if ft == 0:
                pred = 0
            elif ft == 1:
                pred = a
            elif ft == 2:
                pred = b
            elif ft == 3:
                pred = (a + b) // 2
            else:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
            enc.append((v - pred) % 256)
        out.append(bytes([ft]) + bytes(enc))
        prev = list(r)
    return b"".join(out)


_ADAM7 = ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2), (0, 1, 1, 2))


def _encode(a, color_type, depth, interlace=False, seed=0):
    """a: (H, W, C) samples. Rows get filter types cycling 0..4 (shifted by seed)."""
    h, w, c = a.shape
    bpp = max(1, c * depth // 8)

    def rows_of(sub):
        rows = []
        for r in sub:
            if depth == 16:
                rows.append(list(r.astype(">u2").tobytes()))
            else:
                rows.append(list(r.astype(np.uint8).tobytes()))
        return rows

    if not interlace:
        passes = [a]
    else:
        passes = [a[y0::dy, x0::dx] for x0, y0, dx, dy in _ADAM7]
        passes = [p for p in passes if p.size]
    raw = b""
    for k, p in enumerate(passes):
        rows = rows_of(p.reshape(p.shape[0], -1))
        raw += _filter_rows(rows, bpp, [(i + seed + k) % 5 for i in range(len(rows))])
    ihdr = struct.pack(">IIBBBBB", w, h, depth, color_type, 0, 0, int(interlace))
    return (
        b"\x89PNG\r\n\x1a\n"
        + _chunk(b"IHDR", ihdr)
        + _chunk(b"tEXt", b"Comment\x00skipped")
        + _chunk(b"IDAT", zlib.compress(raw)[:7])
        + _chunk(b"IDAT", zlib.compress(raw)[7:])
        + _chunk(b"IEND", b"")
    )


@pytest.mark.parametrize("interlace", [False, True])
@pytest.mark.parametrize(
    "color_type,depth,c", [(0, 8, 1), (0, 16, 1), (2, 8, 3), (2, 16, 3), (4, 8, 2), (6, 8, 4), (6, 16, 4)]
)
def test_all_filters_and_adam7(color_type, depth, c, interlace):
    top = 65535 if depth == 16 else 255
    a = _smooth(21, 19, c, top)
    data = _encode(a, color_type, depth, interlace, seed=color_type)
    out = read_png(data)
    assert out["interlaced"] is interlace
    np.testing.assert_array_equal(out["pixels"], a)
    # the second reader agrees on the file itself
    ref = np.asarray(Image.open(io.BytesIO(data)))
    if depth == 8:
        np.testing.assert_array_equal(out["pixels"].reshape(ref.shape), ref)


def test_low_bit_depth_gray_with_filters():
    a = RNG.integers(0, 4, size=(9, 13, 1))
    # pack 2-bit samples by hand, then filter the packed bytes (bpp = 1)
    h, w, _ = a.shape
    rows = []
    for r in a[..., 0]:
        bits = "".join(f"{v:02b}" for v in r)
        bits += "0" * (-len(bits) % 8)
        rows.append([int(bits[i : i + 8], 2) for i in range(0, len(bits), 8)])
    raw = _filter_rows(rows, 1, [i % 5 for i in range(h)])
    data = (
        b"\x89PNG\r\n\x1a\n"
        + _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 2, 0, 0, 0, 0))
        + _chunk(b"IDAT", zlib.compress(raw))
        + _chunk(b"IEND", b"")
    )
    out = read_png(data)
    np.testing.assert_array_equal(out["pixels"], a.astype(np.uint8))
    np.testing.assert_allclose(read_png_gray(data), a[..., 0] / 3.0, atol=1e-7)


# ------------------------------------------------------------------------------------------- bad files
def test_bad_files(tmp_path):
    good = _pillow_png(Image.fromarray(_smooth(8, 8, 1, 255)[..., 0], "L"))
    cases = {
        "not a PNG": b"GIF89a" + b"\0" * 40,
        "truncated": good[: len(good) // 2],
        "damaged": good[:40] + bytes([good[40] ^ 0xFF]) + good[41:],
    }
    for fragment, data in cases.items():
        with pytest.raises(PNGError, match=fragment):
            read_png(data)
    with pytest.raises(PNGError, match="no such file"):
        read_png(tmp_path / "missing.png")
    with pytest.raises(PNGError, match="directory"):
        read_png(tmp_path)
    p = tmp_path / "ok.png"
    p.write_bytes(good)
    assert read_png_gray(p).shape == (8, 8)
