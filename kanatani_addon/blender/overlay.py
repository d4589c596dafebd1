# SPDX-License-Identifier: GPL-3.0-or-later
"""The gpu draw callback of the Image Editor overlay: draws the geometry of ui/overlay.py.

:func:`draw_callback` (registered with ``SpaceImageEditor.draw_handler_add``) builds the overlay of the shown
image (ui.overlay.build_overlay: marks, last result, the tool's preview) and draws it with gpu and blf, with
the tool's hint line, the loupe and the precise-mode cross when the marking tool is active. Positions are
image pixels (top-left origin, y down) mapped to region pixels by :class:`ViewTransform`.
"""

import math
import time
from dataclasses import replace

import bpy

from ..ui.batching import image_space_packable, map_prepared, pack_image_space, prepare_overlay
from ..ui.overlay import (
    GRID_COLOR,
    OverlayCache,
    build_overlay,
    dot_spacing,
    edge_point_overlay,
    expand,
    hover_overlay,
    target_label,
    view_extent,
)
from ..ui.overlay import rejected_segments as ui_rejected_segments
from ..ui.snap_precision import loupe_magnification
from ..ui.tool import MarkingTool
from .live import marks_revision, once_per_change

_handle = None
_shaders = {}
_result_cache = {"text": None, "result": None}
draw_errors = []  # messages of failed draws (the callback must never raise; tests read this)


class ViewTransform:
    """Image pixels <-> region pixels of an Image Editor's window region (an affine map).

    view2d maps region pixels to image UV (0..1 from the bottom-left); x = u W, y = (1 - v) H.
    """

    def __init__(self, view2d, image_size, probe=1000.0):
        width, height = float(image_size[0]), float(image_size[1])
        u0, v0 = view2d.region_to_view(0.0, 0.0)
        u1, v1 = view2d.region_to_view(probe, probe)
        # region pixels per image pixel along x and y (y flips: image y runs down, region y up)
        self.sx = probe / ((u1 - u0) * width)
        self.sy = probe / ((v1 - v0) * height)
        self.u0, self.v0 = u0, v0
        self.width, self.height = width, height

    def to_region(self, x, y):
        return (
            (x / self.width - self.u0) * self.width * self.sx,
            ((1.0 - y / self.height) - self.v0) * self.height * self.sy,
        )

    def to_image(self, rx, ry):
        return (
            (rx / (self.width * self.sx) + self.u0) * self.width,
            (1.0 - (ry / (self.height * self.sy) + self.v0)) * self.height,
        )

    @property
    def pixel_size(self):
        """Image pixels per screen pixel."""
        return 1.0 / self.sx

    @property
    def affine(self):
        """(ax, bx, ay, by) with region = (ax x + bx, ay y + by) for image pixel (x, y)."""
        return (
            self.sx,
            -self.u0 * self.width * self.sx,
            -self.sy,
            (1.0 - self.v0) * self.height * self.sy,
        )


def _shader(name, *fallbacks):
    import gpu

    for candidate in (name, *fallbacks):
        if candidate in _shaders:
            return _shaders[candidate]
        try:
            _shaders[candidate] = gpu.shader.from_builtin(candidate)
            return _shaders[candidate]
        except (ValueError, TypeError):
            continue
    raise ValueError(f"none of the shaders {name}, {fallbacks} exists")


_formats = {}  # (id of a shader in _shaders, attribute sizes) -> GPUVertFormat


def _batch(shader, kind, content):
    """A GPUBatch of ``kind`` ('LINES', 'TRIS') for ``shader`` with the vertex attributes ``content``
    ({name: (N, k) array or list of k-tuples}): gpu_extras' batch_for_shader, with the vertex format made
    once per shader and attribute sizes (asking the shader for its attributes at every batch cost more than
    filling them)."""
    import gpu

    sizes = []
    count = None
    for name, data in content.items():
        shape = getattr(data, "shape", None)
        size = (shape[1] if len(shape) > 1 else 1) if shape is not None else len(data[0])
        sizes.append((name, size))
        count = len(data) if count is None else count
    key = (id(shader), tuple(sizes))  # the shaders are kept in _shaders: their ids stay theirs
    fmt = _formats.get(key)
    if fmt is None:
        types = dict(shader.attrs_info_get())
        fmt = gpu.types.GPUVertFormat()
        for name, attr_type in types.items():
            size = dict(sizes).get(name, 1)
            comp = "F32" if attr_type in {"FLOAT", "VEC2", "VEC3", "VEC4", "MAT3", "MAT4"} else "I32"
            fmt.attr_add(id=name, comp_type=comp, len=size, fetch_mode="FLOAT" if comp == "F32" else "INT")
        _formats[key] = fmt
    vbo = gpu.types.GPUVertBuf(fmt, count)
    for name, data in content.items():
        vbo.attr_fill(name, data)
    return gpu.types.GPUBatch(type=kind, buf=vbo)


def _draw_batch(batch, shader):
    """batch.draw(shader), its time added to the callback's draw time (with software GL, the rasterising
    happens inside the draw calls: that is not the callback's Python time, bench/overlay_timing.md)."""
    started = _gpu_clock()
    batch.draw(shader)
    _gpu_time(started)


def _draw_lines(coords, color, width, viewport):
    """Region-space segments (a flat list of point pairs) with the polyline shader (wide, smooth lines)."""
    if not coords:
        return

    shader = _shader("POLYLINE_UNIFORM_COLOR")
    batch = _batch(shader, "LINES", {"pos": coords})
    shader.bind()
    shader.uniform_float("viewportSize", viewport)
    shader.uniform_float("lineWidth", float(width))
    shader.uniform_float("color", tuple(color))
    _draw_batch(batch, shader)


def _draw_tris(coords, color):
    if not coords:
        return

    shader = _shader("UNIFORM_COLOR")
    batch = _batch(shader, "TRIS", {"pos": coords})
    shader.bind()
    shader.uniform_float("color", tuple(color))
    _draw_batch(batch, shader)


def _circle(center, radius, count=24):
    cx, cy = center
    return [
        (cx + radius * math.cos(2 * math.pi * k / count), cy + radius * math.sin(2 * math.pi * k / count))
        for k in range(count)
    ]


def _disc_tris(center, radius):
    ring = _circle(center, radius, 8 if radius < 3.0 else 24)  # dots need no round outline
    tris = []
    for k in range(len(ring)):
        tris += [center, ring[k], ring[(k + 1) % len(ring)]]
    return tris


def _ring_lines(center, radius):
    ring = _circle(center, radius)
    lines = []
    for k in range(len(ring)):
        lines += [ring[k], ring[(k + 1) % len(ring)]]
    return lines


def _draw_label(label, transform, ui_scale):
    """A ui.overlay Label at its image position, offset and sized in UI-scaled pixels."""
    x, y = transform.to_region(*label.position)
    _draw_text(
        label.text,
        x + label.offset[0] * ui_scale,
        y + label.offset[1] * ui_scale,
        label.size * ui_scale,
        label.color,
    )


def _draw_text(text, x, y, size, color, shadow=True):
    import blf

    font = 0
    blf.size(font, size)
    blf.color(font, *color)
    if shadow:
        blf.enable(font, blf.SHADOW)
        blf.shadow(font, 3, 0.0, 0.0, 0.0, 0.9)
        blf.shadow_offset(font, 1, -1)
    blf.position(font, x, y, 0)
    started = _gpu_clock()
    blf.draw(font, text)
    _gpu_time(started)
    if shadow:
        blf.disable(font, blf.SHADOW)


class Frame:
    """An overlay packed into gpu batches (ui.batching): one batch per primitive kind, made once per change
    of what is drawn and drawn again as long as nothing changes (the cursor moving over the image, the
    loupe). ``batches``: [(kind 'LINES' | 'TRIS', width px or None, GPUBatch)]; ``labels``: blf texts."""

    def __init__(self, overlay, affine, ui_scale, prepared=None, loupe=None):
        """prepared, loupe: the ui.batching.Prepared arrays and the ui.loupe.LoupeMarks of this overlay
        from a frame drawn in another view (a pan or zoom maps them again; nothing else is redone)."""
        started = time.perf_counter()
        self.prepared = prepared if prepared is not None else prepare_overlay(overlay, ui_scale)
        packed = map_prepared(self.prepared, affine)
        packed_at = time.perf_counter()
        self.overlay = overlay
        self.labels = packed.labels
        self.batch_count = packed.batch_count
        self.batches = []
        self.line_count = len(packed.lines)
        line_shader = _shader("POLYLINE_FLAT_COLOR", "POLYLINE_SMOOTH_COLOR")
        tri_shader = _shader("FLAT_COLOR", "SMOOTH_COLOR")
        for width, pos, col in packed.lines:
            self.batches.append(("LINES", width, _batch(line_shader, "LINES", {"pos": pos, "color": col})))
        if packed.tris is not None:
            pos, col = packed.tris
            self.batches.append(("TRIS", None, _batch(tri_shader, "TRIS", {"pos": pos, "color": col})))
        for width, pos, col in packed.rings:
            self.batches.append(("LINES", width, _batch(line_shader, "LINES", {"pos": pos, "color": col})))
        self.times = (packed_at - started, time.perf_counter() - packed_at)  # pack, gpu batches (s)
        self._loupe = loupe

    def loupe_marks(self):
        """The marks the loupe shows, as arrays (ui.loupe.LoupeMarks), made at the first loupe drawn."""
        if self._loupe is None:
            from ..ui.loupe import LoupeMarks

            self._loupe = LoupeMarks(self.overlay)
        return self._loupe

    def draw(self, viewport, lines=True, discs=True, labels=True):
        """Draw the segments (``lines``), then the discs and rings (``discs``), then the ``labels``: the
        draw callback puts the edge points' layer between the marks' segments and their handles."""
        line_shader = _shader("POLYLINE_FLAT_COLOR", "POLYLINE_SMOOTH_COLOR")
        tri_shader = _shader("FLAT_COLOR", "SMOOTH_COLOR")
        started = _gpu_clock()
        chosen = self.batches[: self.line_count] if lines else []
        if discs:
            chosen = chosen + self.batches[self.line_count :]
        bound = None
        for kind, width, batch in chosen:
            if kind == "LINES":
                if bound != "LINES":
                    line_shader.bind()
                    line_shader.uniform_float("viewportSize", viewport)
                    bound = "LINES"
                line_shader.uniform_float("lineWidth", float(width))
                batch.draw(line_shader)
            else:
                if bound != "TRIS":
                    tri_shader.bind()
                    bound = "TRIS"
                batch.draw(tri_shader)
        # the time in batch.draw: with software GL (the benchmark's virtual screen) the rasterising itself
        _gpu_time(started)
        for x, y, text, size, color in self.labels if labels else ():
            _draw_text(text, x, y, size, color)


# The edge points' dots drawn through the view's affine map on the gpu: each vertex is its disc's centre in
# image pixels plus an offset in screen pixels, so that a pan or a zoom changes two uniforms, not 60 000
# vertices. The projection is the region's own (gpu.matrix), as the builtin shaders use.
_DOT_VERTEX = """
void main()
{
  vec2 region = vec2(pos.x * affine.x + affine.y, pos.y * affine.z + affine.w) + offset;
  gl_Position = projection * vec4(region, 0.0, 1.0);
  finalColor = color;
}
"""
_DOT_FRAGMENT = """
void main()
{
  fragColor = finalColor;
}
"""


def _dot_shader():
    """The image-space dot shader, or None where it cannot be made (then the edge points are packed in
    region pixels like the rest, and packed again at every change of the view)."""
    if "kanatani_dots" in _shaders:
        return _shaders["kanatani_dots"]
    shader = None
    try:
        import gpu

        iface = gpu.types.GPUStageInterfaceInfo("kanatani_dots_iface")
        iface.smooth("VEC4", "finalColor")
        info = gpu.types.GPUShaderCreateInfo()
        info.push_constant("MAT4", "projection")
        info.push_constant("VEC4", "affine")
        info.vertex_in(0, "VEC2", "pos")
        info.vertex_in(1, "VEC2", "offset")
        info.vertex_in(2, "VEC4", "color")
        info.vertex_out(iface)
        info.fragment_out(0, "VEC4", "fragColor")
        info.vertex_source(_DOT_VERTEX)
        info.fragment_source(_DOT_FRAGMENT)
        shader = gpu.shader.create_from_info(info)
    except Exception as err:  # noqa: BLE001 - any failure of a custom shader: fall back to region pixels
        if len(draw_errors) < 20:
            draw_errors.append(f"the dot shader: {type(err).__name__}: {err}")
        shader = None
    _shaders["kanatani_dots"] = shader
    return shader


class ImageFrame:
    """A layer of segments and filled discs packed once in image pixels (ui.batching.pack_image_space) and
    drawn through the view's affine map: the segments under a gpu.matrix translate and scale (the polyline
    shader keeps its width in screen pixels), the discs with the dot shader."""

    def __init__(self, overlay, ui_scale, dot_shader):

        started = time.perf_counter()
        packed = pack_image_space(overlay, ui_scale)
        packed_at = time.perf_counter()
        self.overlay = overlay
        self.batch_count = packed.batch_count
        self.dot_shader = dot_shader
        line_shader = _shader("POLYLINE_FLAT_COLOR", "POLYLINE_SMOOTH_COLOR")
        self.lines = [
            (width, _batch(line_shader, "LINES", {"pos": pos, "color": col}))
            for width, pos, col in packed.lines
        ]
        self.tris = None
        if packed.tris is not None:
            pos, offset, col = packed.tris
            self.tris = _batch(dot_shader, "TRIS", {"pos": pos, "offset": offset, "color": col})
        self.times = (packed_at - started, time.perf_counter() - packed_at)

    def draw(self, viewport, affine):
        import gpu

        started = _gpu_clock()
        ax, bx, ay, by = affine
        line_shader = _shader("POLYLINE_FLAT_COLOR", "POLYLINE_SMOOTH_COLOR")
        with gpu.matrix.push_pop():
            gpu.matrix.translate((bx, by))
            gpu.matrix.scale((ax, ay))
            for width, batch in self.lines:
                line_shader.bind()
                line_shader.uniform_float("viewportSize", viewport)
                line_shader.uniform_float("lineWidth", float(width))
                batch.draw(line_shader)
        if self.tris is not None:
            shader = self.dot_shader
            shader.bind()
            shader.uniform_float("projection", gpu.matrix.get_projection_matrix())
            shader.uniform_float("affine", (ax, bx, ay, by))
            self.tris.draw(shader)
        _gpu_time(started)


# The last frame drawn per Image Editor area: {area pointer: (key, Frame, what the key's ids refer to)}, and
# the last layer of edge points: {area pointer: (key, Frame, edge points)}.
_frames = {}
_edge_frames = {}
_spacings = {}  # the edge-point dot spacing last drawn per area (image pixels)
# What build_overlay keeps between frames (each line's geometry, the result's): a drag rebuilds one line.
_cache = OverlayCache()
# Of each frame built: (build_overlay s, pack s, gpu batches s) of the marks and of the edge points' layer.
build_timings = []
# Python time of the last draw callbacks, seconds, and how many frames were built or drawn again from the
# cache (bench/overlay_timing.md reads them in the real GUI).
timings = []
gl_timings = []  # of each callback, the part spent in the gpu draw calls (batch.draw, blf.draw)
# The same as CPU time of Blender's main thread (time.thread_time): on a machine shared with other work the
# wall time also counts the moments the thread waited for a core.
cpu_timings = []
gl_cpu_timings = []
_gl_time = [0.0, 0.0]


def _gpu_clock():
    return time.perf_counter(), time.thread_time()


def _gpu_time(started):
    """Add the wall and CPU time since ``started`` (_gpu_clock) to the callback's draw-call time."""
    _gl_time[0] += time.perf_counter() - started[0]
    _gl_time[1] += time.thread_time() - started[1]


frame_counts = {"built": 0, "reused": 0}
# The benchmark's "before": build the overlay at every redraw and draw it one batch per run of one colour.
legacy_drawing = False
_TIMINGS_KEPT = 2000


def draw_overlay(overlay, transform, viewport, ui_scale=1.0):
    """Draw an :class:`Overlay` into the current region (called inside a POST_PIXEL draw handler), with
    one gpu batch per primitive kind (:class:`Frame`)."""
    Frame(overlay, transform.affine, ui_scale).draw(viewport)


def draw_overlay_per_run(overlay, transform, viewport, ui_scale=1.0):
    """The former way: one batch per run of same-coloured segments (kept for the benchmark's comparison,
    bench/overlay_timing.md)."""
    # consecutive segments with the same colour and width go into one batch; order is kept
    batch, key = [], None
    for seg in expand(overlay.segments):
        k = (seg.color, seg.width)
        if k != key and batch:
            _draw_lines(batch, key[0], key[1] * ui_scale, viewport)
            batch = []
        key = k
        batch += [transform.to_region(*seg.p1), transform.to_region(*seg.p2)]
    if batch:
        _draw_lines(batch, key[0], key[1] * ui_scale, viewport)
    # consecutive filled discs of one colour go into one batch too (hundreds of edge points)
    tris, key = [], None
    for disc in expand(overlay.discs):
        c = transform.to_region(*disc.center)
        if disc.filled:
            if disc.color != key and tris:
                _draw_tris(tris, key)
                tris = []
            key = disc.color
            tris += _disc_tris(c, disc.radius * ui_scale)
            continue
        if tris:
            _draw_tris(tris, key)
            tris, key = [], None
        _draw_lines(_ring_lines(c, disc.radius * ui_scale), disc.color, disc.ring_width * ui_scale, viewport)
    if tris:
        _draw_tris(tris, key)
    for label in overlay.labels:
        _draw_label(label, transform, ui_scale)


def _side_regions(area, region):
    """Screen pixels covered by the toolbar (left) and the sidebar (right) over the window region."""
    left = right = 0
    for r in area.regions:
        if r.width <= 1 or r.height <= 1:
            continue
        if r.type == "TOOLS":
            left = max(left, r.x + r.width - region.x)
        elif r.type == "UI":
            right = max(right, region.x + region.width - r.x)
    return max(left, 0), max(right, 0)


def _draw_text_box(text, x, y, ui_scale, color=(1.0, 1.0, 1.0, 0.95)):
    """One line of text on a dark box, its baseline at (x, y) region pixels; returns the box's top y."""
    import blf

    size = 12 * ui_scale
    blf.size(0, size)
    width, height = blf.dimensions(0, text)
    pad = 5 * ui_scale
    lo_x, lo_y, hi_x, hi_y = x - pad, y - pad, x + width + pad, y + height + pad
    _draw_tris(
        [(lo_x, lo_y), (hi_x, lo_y), (hi_x, hi_y), (lo_x, lo_y), (hi_x, hi_y), (lo_x, hi_y)],
        (0.0, 0.0, 0.0, 0.6),
    )
    _draw_text(text, x, y, size, color)
    return hi_y


def _draw_hud(context, overlay, hint, ui_scale, message=""):
    """The hint line, the last gesture's message above it (what the snap on release said) and, in grid
    mode, the P1..P9 numbering diagram at the bottom-left of the region."""
    region = context.region
    left, _ = _side_regions(context.area, region)
    x0 = left + 12 * ui_scale
    y0 = 12 * ui_scale
    top = y0
    if hint:
        top = _draw_text_box(hint, x0, y0, ui_scale)
    if message:
        top = _draw_text_box(message, x0, top + 9 * ui_scale, ui_scale, (1.0, 0.85, 0.45, 1.0))
    if not overlay.grid_diagram:
        return
    cell = 26 * ui_scale
    base_y = top + 10 * ui_scale if message else y0 + 26 * ui_scale
    viewport = (region.width, region.height)

    # the board outline: three rows and three columns through the cell centres
    def centre(col, row):
        return (x0 + cell * (col + 0.5), base_y + cell * (2 - row + 0.5))

    lines = []
    for i in range(3):
        lines += [centre(0, i), centre(2, i), centre(i, 0), centre(i, 2)]
    lo_x, lo_y, hi_x, hi_y = x0 - 4, base_y - 4, x0 + 3 * cell + 4, base_y + 3 * cell + 4
    _draw_tris(
        [(lo_x, lo_y), (hi_x, lo_y), (hi_x, hi_y), (lo_x, lo_y), (hi_x, hi_y), (lo_x, hi_y)],
        (0.0, 0.0, 0.0, 0.55),
    )
    _draw_lines(lines, (0.7, 0.7, 0.7, 0.7), 1.0 * ui_scale, viewport)
    for text, col, row, state in overlay.grid_diagram:
        cx, cy = centre(col, row)
        if state == "next":
            _draw_tris(_disc_tris((cx, cy), 10 * ui_scale), (1.0, 1.0, 1.0, 0.95))
            color = (0.0, 0.0, 0.0, 1.0)
        elif state == "set":
            _draw_tris(_disc_tris((cx, cy), 9 * ui_scale), GRID_COLOR)
            color = (0.0, 0.0, 0.0, 1.0)
        else:
            _draw_lines(_ring_lines((cx, cy), 9 * ui_scale), (0.8, 0.8, 0.8, 0.8), 1.0 * ui_scale, viewport)
            color = (0.9, 0.9, 0.9, 1.0)
        _draw_text(text, cx - 7 * ui_scale, cy - 4 * ui_scale, 10 * ui_scale, color, shadow=False)


def _draw_loupe(context, image, overlay, transform, options, ui_scale, loupe_marks=None):
    """A magnified view of the image around the tool's cursor, with the marks and a crosshair.

    Image pixels are drawn as squares at least LOUPE_LEAST_PX wide (ui.snap_precision), each of its own
    colour (ui.loupe.pixel_quads), the marks near the cursor in as many batches as they have line widths
    (ui.loupe), all of it clipped to the loupe's square by the scissor test, whose rectangle is in the
    region's own pixels (the Image Editor's main region draws into its own framebuffer). loupe_marks:
    [ui.loupe.LoupeMarks] of the layers drawn (default: of ``overlay``).
    """
    import gpu

    from ..ui.loupe import LoupeMarks, loupe_lines, pixel_quads
    from .tool import session

    if loupe_marks is None:
        loupe_marks = [LoupeMarks(overlay)]
    cursor = overlay.cursor
    mouse = session.mouse_region
    region = context.region
    if cursor is None or mouse is None:
        return
    if not (_EDGE < mouse[0] < region.width - _EDGE and _EDGE < mouse[1] < region.height - _EDGE):
        return
    size = 150.0 * ui_scale
    # loupe pixels per image pixel: the view's zoom times the loupe's, but an image pixel at least 8 px wide,
    # so that an end can be placed to half a pixel on a big photo at its Home zoom
    zoom = loupe_magnification(transform.sx, options.loupe_zoom, ui_scale)
    gap = 28.0 * ui_scale
    left, right = _side_regions(context.area, region)
    x = mouse[0] + gap
    if x + size > region.width - right:
        x = mouse[0] - gap - size
    y = mouse[1] + gap
    if y + size > region.height:
        y = mouse[1] - gap - size
    x, y = max(x, left), max(y, 0.0)
    cx, cy = x + size / 2.0, y + size / 2.0
    half = size / 2.0 / zoom  # image pixels from the loupe centre to its edge
    viewport = (region.width, region.height)

    quad = [(x, y), (x + size, y), (x + size, y + size), (x, y), (x + size, y + size), (x, y + size)]
    _draw_tris(quad, (0.05, 0.05, 0.05, 1.0))
    width, height = int(image.size[0]), int(image.size[1])
    gpu.state.scissor_test_set(True)
    gpu.state.scissor_set(int(x), int(y), int(math.ceil(size)), int(math.ceil(size)))
    try:
        # the image pixels inside the loupe, each a square of its own colour (ui.loupe.pixel_quads)
        pos, texcoord = pixel_quads(cursor, half, (width, height), (cx, cy), zoom)
        if len(pos):
            try:
                texture = gpu.texture.from_image(image)
            except (RuntimeError, ValueError):
                texture = None
            if texture is not None:
                # colour-managed like the editor's own image
                shader = _shader("IMAGE_SCENE_LINEAR_TO_REC709_SRGB", "IMAGE")
                batch = _batch(shader, "TRIS", {"pos": pos, "texCoord": texcoord})
                shader.bind()
                shader.uniform_sampler("image", texture)
                _draw_batch(batch, shader)
        # the marks near the cursor only (the loupe shows a few dozen image pixels), magnified
        lines, handles = [], []
        for shown in loupe_marks:
            more_lines, more_handles = loupe_lines(shown, cursor, (cx, cy), zoom, half * 1.5)
            lines += more_lines
            handles += more_handles
        line_shader = _shader("POLYLINE_FLAT_COLOR", "POLYLINE_SMOOTH_COLOR")
        for line_width, pos, col in lines:
            batch = _batch(line_shader, "LINES", {"pos": pos, "color": col})
            line_shader.bind()
            line_shader.uniform_float("viewportSize", viewport)
            line_shader.uniform_float("lineWidth", float(line_width) * ui_scale)
            _draw_batch(batch, line_shader)
        radius = 2.0 * zoom if zoom < 4 else 6.0 * ui_scale
        for centers, color in handles:
            rings = []
            for c in centers.tolist():
                rings += _ring_lines(c, radius)
            _draw_lines(rings, color, 1.0 * ui_scale, viewport)
    finally:
        gpu.state.scissor_test_set(False)
    arm, hole = 14.0 * ui_scale, 3.0 * ui_scale
    cross = [
        (cx - arm, cy),
        (cx - hole, cy),
        (cx + hole, cy),
        (cx + arm, cy),
        (cx, cy - arm),
        (cx, cy - hole),
        (cx, cy + hole),
        (cx, cy + arm),
    ]
    _draw_lines(cross, (0.0, 0.0, 0.0, 0.9), 3.0 * ui_scale, viewport)
    _draw_lines(cross, (1.0, 1.0, 1.0, 1.0), 1.2 * ui_scale, viewport)
    frame = [
        (x, y),
        (x + size, y),
        (x + size, y),
        (x + size, y + size),
        (x + size, y + size),
        (x, y + size),
        (x, y + size),
        (x, y),
    ]
    _draw_lines(frame, (1.0, 1.0, 1.0, 0.9), 1.5 * ui_scale, viewport)
    _draw_text(
        f"x {cursor[0]:.2f}  y {cursor[1]:.2f}",
        x + 4 * ui_scale,
        y + 4 * ui_scale,
        10 * ui_scale,
        (1.0, 1.0, 1.0, 0.95),
    )


_EDGE = 6


def _stored_result(image):
    """(result dict or None, stale) of an image, parsing result_json only when it changed."""
    from . import problem

    text = image.kanatani.result_json
    if not text:
        return None, False
    if _result_cache["text"] != text:
        _result_cache["text"] = text
        _result_cache["result"] = problem.result_from_image(image)
    result = _result_cache["result"]
    return result, result is not None and not problem.shown_result_is_current(image)


def draw_callback():
    """The Image Editor's POST_PIXEL handler: marks, solution and tool feedback for the shown image."""
    context = bpy.context
    started, cpu = time.perf_counter(), time.thread_time()
    _gl_time[0] = _gl_time[1] = 0.0
    try:
        _draw(context)
        timings.append(time.perf_counter() - started)
        cpu_timings.append(time.thread_time() - cpu)
        gl_timings.append(_gl_time[0])
        gl_cpu_timings.append(_gl_time[1])
        if len(timings) > _TIMINGS_KEPT:
            for kept in (timings, cpu_timings, gl_timings, gl_cpu_timings):
                del kept[: len(kept) - _TIMINGS_KEPT]
    except Exception as err:  # noqa: BLE001 - a draw handler must never raise: it would spam every redraw
        if len(draw_errors) < 20:
            draw_errors.append(f"{type(err).__name__}: {err}")
            print(f"Kanatani Calibration: overlay drawing failed ({type(err).__name__}: {err})")


def _draw(context):
    import gpu

    from .detect_ops import rejected_key, rejected_segments
    from .tool import image_marks, session, tool_is_active

    space = context.space_data
    region = context.region
    if space is None or region is None or space.type != "IMAGE_EDITOR":
        return
    image = space.image
    if image is None or getattr(image, "kanatani", None) is None:
        return
    overlay_settings = getattr(space, "overlay", None)
    if overlay_settings is not None and not overlay_settings.show_overlays:
        return
    width, height = int(image.size[0]), int(image.size[1])
    if width <= 0 or height <= 0:
        return
    active = tool_is_active(context) and space.mode == "VIEW"
    marks = _drawn_marks(image, image_marks)
    result, stale = _stored_result(image)
    preview = None
    if active and session.image_name == image.name and session.area == context.area.as_pointer():
        preview = session.tool.preview(marks)
    if result is None and preview is None and not _has_marks(marks):
        return
    transform = ViewTransform(region.view2d, (width, height))
    visible = (*transform.to_image(0.0, region.height), *transform.to_image(region.width, 0.0))
    # in steps of the view: a pan or zoom within one keeps the clipped lines and the dots (OverlayCache)
    extent = view_extent((width, height), visible)
    edge_points, magnification = shown_edge_points(image, context)
    ui_scale = context.preferences.system.ui_scale
    # Everything but the cursor decides what is drawn; the cursor's own marks (the cross, the set's name,
    # the loupe) are drawn apart, so that moving the mouse redraws a cached frame.
    # The hover highlight is drawn on top of the cached frame (hover_overlay): gliding over many lines
    # changes the hovered line at every motion, and the rest of the frame with it would be built again.
    still = (
        replace(preview, cursor=None, hover=None) if preview is not None and preview.drag is None else None
    )
    if preview is not None and preview.drag is not None:
        still = replace(preview, cursor=None)
    slot = context.area.as_pointer()
    # dots 3 to 6 screen pixels apart (a dot per edge point would be a solid line at low zoom); the
    # spacing stays while the zoom keeps it in that range, so that a zoom redraws the same dots
    spacing = dot_spacing(transform.pixel_size, ui_scale, previous=_spacings.get(slot))
    _spacings[slot] = spacing
    if legacy_drawing:
        _draw_legacy(context, marks, result, preview, extent, stale, edge_points, magnification, spacing)
        return
    # while a line (or its end) is dragged, or a new one drawn, the frame without it is kept and the line
    # alone is built at every motion
    dragging = marks.mode == "LINES" and still is not None and still.drag in ("ENDPOINT", "LINE", "NEW_LINE")
    base = replace(still, line=None) if dragging else still
    key = (
        id(marks),
        image.kanatani.result_json,
        stale,
        base,
        transform.affine,
        extent,
        ui_scale,
        rejected_key(image),
    )
    cached = _frames.get(slot)
    if cached is not None and cached[0] != key and _same_but_view(cached[0], key):
        # a pan or a zoom: the same overlay in image pixels, mapped again
        old = cached[1]
        frame = Frame(old.overlay, transform.affine, ui_scale, prepared=old.prepared, loupe=old._loupe)
        cached = _frames[slot] = (key, frame, marks)
        frame_counts["built"] += 1
        _record_build("marks", 0.0, frame)
    if cached is None or cached[0] != key:
        started = time.perf_counter()
        layer = "still" if dragging else None
        overlay = build_overlay(
            marks, result, base, extent=extent, result_stale=stale, cache=_cache, layer=layer
        )
        rejected = rejected_segments(image)  # the line detection's, on request: beneath the marks
        if rejected is not None:
            overlay.segments[:0] = ui_rejected_segments(rejected, extent)
        built = time.perf_counter() - started
        if len(_frames) > 8:
            _frames.clear()
        # the entry holds the marks whose id is in the key, so that no other object gets it
        cached = _frames[slot] = (key, Frame(overlay, transform.affine, ui_scale), marks)
        frame_counts["built"] += 1
        _record_build("marks", built, cached[1])
    else:
        frame_counts["reused"] += 1
    frame = cached[1]
    top = None
    if dragging:
        started = time.perf_counter()
        moving = build_overlay(
            marks, result, still, extent=extent, result_stale=stale, cache=_cache, layer="dragged"
        )
        built = time.perf_counter() - started
        top = Frame(moving, transform.affine, ui_scale)
        _record_build("dragged line", built, top)
    edges = _edge_layer(slot, marks, edge_points, still, magnification, spacing, transform, ui_scale)
    overlay = frame.overlay
    overlay.cursor = preview.cursor if preview is not None else None
    viewport = (region.width, region.height)
    gpu.state.blend_set("ALPHA")
    try:
        # the marks' segments, the edge points' ticks and dots over them, the handles and labels on top
        frame.draw(viewport, discs=False, labels=False)
        if top is not None:
            top.draw(viewport, discs=False, labels=False)
        if isinstance(edges, ImageFrame):
            edges.draw(viewport, transform.affine)
        elif edges is not None:
            edges.draw(viewport)
        frame.draw(viewport, lines=False, labels=False)
        if top is not None:
            top.draw(viewport, lines=False)
        frame.draw(viewport, lines=False, discs=False)
        if preview is not None and preview.drag is None and preview.hover is not None:
            Frame(hover_overlay(marks, preview.hover), transform.affine, ui_scale).draw(viewport)
        _draw_tool_feedback(context, image, marks, preview, frame, top, transform, ui_scale, active)
    finally:
        gpu.state.blend_set("NONE")


def _draw_tool_feedback(context, image, marks, preview, frame, top, transform, ui_scale, active):
    """What follows the cursor: the target set's name, the precise-mode cross, the hint line and the loupe
    (drawn over the cached frame ``frame`` and the dragged line's ``top``, which may be None)."""
    from .tool import session, tool_options

    overlay = frame.overlay
    viewport = (context.region.width, context.region.height)
    label = target_label(marks, preview) if active else None
    if label is not None:
        _draw_label(label, transform, ui_scale)
    if active:
        if preview is not None and preview.cursor is not None and (preview.precise or preview.drag):
            cx, cy = transform.to_region(*preview.cursor)
            arm = 6 * ui_scale
            _draw_lines(
                [(cx - arm, cy), (cx + arm, cy), (cx, cy - arm), (cx, cy + arm)],
                (1.0, 1.0, 1.0, 1.0),
                1.0 * ui_scale,
                viewport,
            )
        tool = session.tool if session.image_name == image.name else MarkingTool()
        _draw_hud(context, overlay, tool.hint(marks), ui_scale, tool.message)
        options = tool_options(context)
        if options is not None and options.show_loupe and preview is not None:
            shown = [frame.loupe_marks()] + ([top.loupe_marks()] if top is not None else [])
            _draw_loupe(context, image, overlay, transform, options, ui_scale, shown)


_VIEW_KEY = 4  # the place of the view's affine map in the frame's key (_draw)


def _same_but_view(a, b):
    """True when two frame keys differ at most in the view's affine map."""
    return a[:_VIEW_KEY] == b[:_VIEW_KEY] and a[_VIEW_KEY + 1 :] == b[_VIEW_KEY + 1 :]


def _record_build(layer, built, frame):
    build_timings.append((layer, built, *frame.times))
    if len(build_timings) > _TIMINGS_KEPT:
        del build_timings[: len(build_timings) - _TIMINGS_KEPT]


def _edge_layer(slot, marks, edge_points, preview, magnification, spacing, transform, ui_scale):
    """The layer of the snapped lines' edge points (ticks and dots): an ImageFrame (drawn through the view's
    affine map), else a Frame; None when none are shown. Kept while the points, the other snapped lines
    and the dot spacing stay as they are, so that neither a drag of a line end (whose own points are
    hidden) nor a pan or a zoom within one spacing step packs thousands of dots again."""
    if not edge_points:
        _edge_frames.pop(slot, None)
        return None
    cached = _edge_frames.get(slot)
    if cached is not None and cached[2] is not edge_points:
        # the same points read again (the marks' counter moved, not the snaps): keep the objects the
        # caches know, so that their ids in the keys stay valid
        try:
            same = cached[2] == edge_points
        except (ValueError, TypeError):  # arrays compare elementwise
            same = False
        if same:
            edge_points = cached[2]
    dragging = preview is not None and preview.drag in ("ENDPOINT", "LINE")
    hidden = (preview.set_index, preview.line_index) if dragging else None
    snapped = tuple(
        marks.line(s, j)
        for s, j, _, _ in edge_points
        if (s, j) != hidden and s < len(marks.line_sets) and j < len(marks.line_sets[s].lines)
    )
    dots = _dot_shader()
    view = None if dots is not None else transform.affine
    key = (id(edge_points), hidden, snapped, view, magnification, spacing, ui_scale)
    if cached is None or cached[0] != key:
        started = time.perf_counter()
        overlay = edge_point_overlay(marks, edge_points, preview, magnification, spacing, cache=_cache)
        built = time.perf_counter() - started
        if len(_edge_frames) > 8:
            _edge_frames.clear()
        if dots is not None and image_space_packable(overlay):
            frame = ImageFrame(overlay, ui_scale, dots)
        else:
            frame = Frame(overlay, transform.affine, ui_scale)
        # the entry holds the edge points whose id is in the key
        cached = _edge_frames[slot] = (key, frame, edge_points)
        _record_build("edge points", built, frame)
    return cached[1]


_marks_cache = {}


def _draw_legacy(context, marks, result, preview, extent, stale, edge_points, magnification, spacing):
    """The draw before issue 11, for the benchmark: the whole overlay built at every redraw, one batch per
    run of one colour (the tool's hint and loupe as in _draw)."""
    import gpu

    from .tool import session, tool_options

    region = context.region
    image = context.space_data.image
    transform = ViewTransform(region.view2d, (int(image.size[0]), int(image.size[1])))
    ui_scale = context.preferences.system.ui_scale
    overlay = build_overlay(
        marks,
        result,
        preview,
        extent=extent,
        result_stale=stale,
        edge_points=edge_points,
        residual_magnification=magnification,
        edge_point_spacing=spacing,
    )
    viewport = (region.width, region.height)
    gpu.state.blend_set("ALPHA")
    try:
        draw_overlay_per_run(overlay, transform, viewport, ui_scale)
        _draw_hud(context, overlay, session.tool.hint(marks), ui_scale, session.tool.message)
        options = tool_options(context)
        if options is not None and options.show_loupe and preview is not None:
            _draw_loupe(context, image, overlay, transform, options, ui_scale)
    finally:
        gpu.state.blend_set("NONE")


def _drawn_marks(image, read):
    """The image's marks as the overlay draws them (``read(image)``: tool.image_marks), read again only when
    they may have changed (live.marks_revision, and what changes without an update callback: the active
    set, the sets' names, axes and sizes)."""
    settings = image.kanatani
    key = (
        marks_revision(),
        image.name,
        tuple(image.size),
        settings.mode,
        settings.active_set_index,
        tuple((s.name, s.axis, s.negate, len(s.lines)) for s in settings.line_sets),
    )
    slot = image.as_pointer()
    cached = _marks_cache.get(slot)
    if cached is None or cached[0] != key:
        if len(_marks_cache) > 16:
            _marks_cache.clear()
        cached = _marks_cache[slot] = (key, read(image))
    return cached[1]


def shown_edge_points(image, context=None):
    """(snap_ops.edge_points_for_overlay(image) or None, the residual magnification of the preferences):
    what the overlay and the raster export draw of the snapped lines; None when the image's "Show Edge
    Points" is off."""
    from . import preferences, snap_ops

    settings = getattr(image, "kanatani_snap", None)
    magnification = preferences.residual_magnification(context)
    if settings is None or not settings.show_edge_points:
        return None, magnification
    entries = once_per_change(image, "edge_points", lambda: snap_ops.edge_points_for_overlay(image))
    return entries, magnification


def _has_marks(marks):
    return (
        any(s.lines for s in marks.line_sets)
        or any(p is not None for p in marks.grid_points)
        or marks.reference_origin is not None
    )


def register():
    global _handle
    if _handle is None:
        _handle = bpy.types.SpaceImageEditor.draw_handler_add(draw_callback, (), "WINDOW", "POST_PIXEL")


def unregister():
    global _handle
    if _handle is not None:
        bpy.types.SpaceImageEditor.draw_handler_remove(_handle, "WINDOW")
        _handle = None
    _shaders.clear()
    _formats.clear()
    _frames.clear()
    _edge_frames.clear()
    _spacings.clear()
    _cache.clear()
    _marks_cache.clear()
    _result_cache.update(text=None, result=None)
