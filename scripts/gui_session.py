# SPDX-License-Identifier: GPL-3.0-or-later
"""Drive the real Blender GUI on a virtual screen: the marking tool with real mouse events, and screenshots.

Runs INSIDE a real Blender (../shared/tools/real-blender), in three modes:

    real-blender run -b --factory-startup --python scripts/gui_session.py -- \
            --mode prepare --zip ZIP --out DIR
        install and enable the built extension in the isolated user directory (BLENDER_USER_RESOURCES), turn
        the splash off, save the preferences and an empty DIR/start.blend to open the GUI with;
    real-blender gui DIR/start.blend --python scripts/gui_session.py -- --mode test --out DIR
        the GUI test: draw lines with the real tool through xdotool (drags, an endpoint drag, Shift precision,
        Esc, Ctrl-click and X deletion, Ctrl+Z), click the nine board points in grid mode, check what is
        stored, take screenshots and check the overlay's colours on them; writes DIR/report.json;
    real-blender gui DIR/start.blend --python scripts/gui_session.py -- --mode screenshots --out DIR
        load a sample, solve it, and take DIR/screen.png with the Calibrate tab open and the overlay showing.

tests/blender/test_gui_marking.py and scripts/gui_screenshots.py launch these. xdotool runs asynchronously
(``subprocess.Popen``) while bpy.app.timers steps this script, because a blocking call would stall Blender's
event loop and a drag would collapse into one point. Blender's region y runs up and X11's runs down:
screen_y = window.height - 1 - (region.y + region_y), screen_x = region.x + region_x (the window sits at the
screen's top-left corner, as it does under Xvfb without a window manager).
"""

import argparse
import importlib
import json
import os
import subprocess
import sys
import time
import traceback

import bpy

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXT_ID = "kanatani_calibration"
MODULE = f"bl_ext.user_default.{EXT_ID}"
WATCHDOG_S = 200.0


def parse_args():
    argv = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else []
    ap = argparse.ArgumentParser(prog="gui_session.py")
    ap.add_argument("--mode", choices=("prepare", "test", "screenshots", "sets", "bench"), required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--zip", default="")
    ap.add_argument("--sample", default="opencv_chessboard/left11")
    ap.add_argument("--images", default="", help="screenshots mode: write overlay.png and panel.png here")
    ap.add_argument("--bench-json", default="", help="bench mode: also write the timings to this JSON file")
    ap.add_argument("--commit", default="", help="bench mode: the commit measured, for the JSON")
    ap.add_argument("--profile", action="store_true", help="bench mode: cProfile the drag (drag_N.txt)")
    ap.add_argument(
        "--panel-scroll",
        type=int,
        default=6,
        help="screenshots mode: mouse-wheel steps that scroll the sidebar down to the result",
    )
    return ap.parse_args(argv)


ARGS = parse_args()
os.makedirs(ARGS.out, exist_ok=True)
REPORT = {"mode": ARGS.mode, "blender": bpy.app.version_string, "checks": [], "errors": [], "done": False}


def installed(name):
    return importlib.import_module(f"{MODULE}.{name}")


def check(name, ok, **values):
    """Record one check (never raises, so that every check is reported)."""
    REPORT["checks"].append({"name": name, "ok": bool(ok), **values})
    print(f"gui_session: {'ok  ' if ok else 'FAIL'} {name} {values if values else ''}", flush=True)
    return ok


def write_report():
    with open(os.path.join(ARGS.out, "report.json"), "w", encoding="utf-8") as fh:
        json.dump(REPORT, fh, indent=1)


def quit_blender():
    write_report()
    bpy.ops.wm.quit_blender()


# --- prepare (background) ---------------------------------------------------------------------------------


def prepare():
    if not ARGS.zip or not os.path.isfile(ARGS.zip):
        REPORT["errors"].append(f"no extension zip at {ARGS.zip!r}")
        write_report()
        return
    res = bpy.ops.extensions.package_install_files(
        filepath=ARGS.zip, repo="user_default", enable_on_install=True, overwrite=True
    )
    check("extension installed", res == {"FINISHED"} and MODULE in bpy.context.preferences.addons)
    prefs = bpy.context.preferences
    prefs.view.show_splash = False
    prefs.use_preferences_save = True
    bpy.ops.wm.save_userpref()
    bpy.ops.wm.read_homefile(use_empty=False)  # the default layout: its 3D viewport becomes the editor
    bpy.ops.wm.save_as_mainfile(filepath=os.path.join(ARGS.out, "start.blend"))
    REPORT["done"] = True
    write_report()


# --- GUI helpers ------------------------------------------------------------------------------------------


class Editor:
    """The Image Editor the test works in: the largest area of the first window, turned into one."""

    def __init__(self, image):
        self.window = bpy.context.window_manager.windows[0]
        areas = sorted(self.window.screen.areas, key=lambda a: a.width * a.height, reverse=True)
        self.area = areas[0]
        self.area.type = "IMAGE_EDITOR"
        self.space = self.area.spaces.active
        self.space.image = image
        self.space.mode = "VIEW"
        self.space.show_region_ui = True
        self.space.show_region_toolbar = True
        self.image = image

    @property
    def region(self):
        return next(r for r in self.area.regions if r.type == "WINDOW")

    @property
    def sidebar(self):
        return next(r for r in self.area.regions if r.type == "UI")

    def override(self, region=None):
        return bpy.context.temp_override(
            window=self.window, screen=self.window.screen, area=self.area, region=region or self.region
        )

    def transform(self):
        overlay = installed("kanatani_addon.blender.overlay")
        return overlay.ViewTransform(self.region.view2d, tuple(self.image.size))

    def screen_of(self, x, y):
        """Integer X11 screen position of image pixel (x, y) and the region position it stands for."""
        rx, ry = self.transform().to_region(x, y)
        rx, ry = int(round(rx)), int(round(ry))
        region = self.region
        return (region.x + rx, self.window.height - 1 - (region.y + ry)), (rx, ry)

    def image_of_region(self, rx, ry):
        """Image pixels of an integer region position, as the tool computes them."""
        states = installed("kanatani_addon.ui.tool")
        return states.region_to_image(self.region.view2d, rx, ry, tuple(self.image.size))

    def redraw(self):
        self.area.tag_redraw()


def xdotool(commands):
    """Run a line of xdotool commands asynchronously and wait (yielding to Blender) until it exits."""
    proc = subprocess.Popen(["bash", "-c", commands])
    while proc.poll() is None:
        yield 0.03


def until(condition, timeout=6.0):
    """Yield to Blender until ``condition()`` holds; returns whether it did within ``timeout`` seconds.

    Every step of a gesture waits for Blender to have seen it (the pointer position, the drag starting,
    the marks changing), so a busy event loop cannot merge a press with the motion after it.
    """
    started = time.monotonic()
    while not condition():
        if time.monotonic() - started > timeout:
            return False
        yield 0.03
    return True


class Pointer:
    """The X11 pointer over the editor, each action synchronised with what the tool's session saw."""

    def __init__(self, editor):
        self.editor = editor
        self.tool = installed("kanatani_addon.blender.tool")
        self.stalls = []  # steps Blender did not confirm in time (reported as a check)

    def region(self, screen):
        window, region = self.editor.window, self.editor.region
        return (screen[0] - region.x, window.height - 1 - screen[1] - region.y)

    def _seen(self, screen):
        want = self.region(screen)
        session = self.tool.session
        return lambda: session.mouse_region is not None and tuple(session.mouse_region) == want

    def _confirm(self, what, condition, timeout=6.0):
        ok = yield from until(condition, timeout)
        if not ok:
            self.stalls.append(what)
        return ok

    def move(self, screen, via=None):
        """Move to ``screen`` (through ``via`` first, so that Blender gets a motion event even in place)."""
        via = via or (screen[0] + 3, screen[1] + 2)
        yield from xdotool(
            f"xdotool mousemove {via[0]} {via[1]} sleep 0.05 mousemove {screen[0]} {screen[1]}"
        )
        yield from self._confirm(f"pointer at {screen}", self._seen(screen))

    def glide(self, a, b, steps=8):
        """Move from a to b in steps, with the button state unchanged; wait until Blender saw b."""
        hops = " ".join(
            f"mousemove {round(a[0] + k * (b[0] - a[0]) / steps)} "
            f"{round(a[1] + k * (b[1] - a[1]) / steps)} sleep 0.03"
            for k in range(1, steps + 1)
        )
        yield from xdotool(f"xdotool {hops}")
        yield from self._confirm(f"pointer at {b}", self._seen(b))

    def press(self, expect_drag=True):
        yield from xdotool("xdotool mousedown 1")
        if expect_drag:
            yield from self._confirm("drag started", lambda: self.tool.session.tool.dragging)

    def release(self):
        yield from xdotool("xdotool mouseup 1")
        yield from self._confirm("drag finished", lambda: not self.tool.session.tool.dragging)
        yield 0.1

    def key(self, name, condition=None):
        yield from xdotool(f"xdotool key {name}")
        if condition is not None:
            yield from self._confirm(f"key {name}", condition)
        yield 0.1

    def hold(self, modifier, down, condition=None):
        yield from xdotool(f"xdotool {'keydown' if down else 'keyup'} {modifier}")
        if condition is not None:
            yield from self._confirm(f"{modifier} {'down' if down else 'up'}", condition)

    def drag(self, a, b, steps=8):
        yield from self.move(a)
        yield from self.press()
        yield from self.glide(a, b, steps)
        yield from self.release()

    def click(self, screen, modifier=None, condition=None):
        yield from self.move(screen)
        if modifier:
            yield from self.hold(modifier, True)
        yield from xdotool("xdotool click 1")
        if modifier:
            yield from self.hold(modifier, False)
        if condition is not None:
            yield from self._confirm(f"click at {screen}", condition)
        yield 0.1


def screenshot(path):
    proc = subprocess.Popen(["import", "-window", "root", path])
    while proc.poll() is None:
        yield 0.1


def read_png(path):
    """(H, W, 3) float, top row first."""
    import numpy as np

    img = bpy.data.images.load(path, check_existing=False)
    width, height = img.size
    flat = np.empty(width * height * img.channels, dtype=np.float32)
    img.pixels.foreach_get(flat)
    bpy.data.images.remove(img)
    return flat.reshape(height, width, -1)[::-1, :, :3]


def lines_of(image):
    return [
        [tuple(round(v, 4) for v in (*ln.p1, *ln.p2)) for ln in s.lines] for s in image.kanatani.line_sets
    ]


def near(a, b, tol):
    return all(abs(float(u) - float(v)) <= tol for u, v in zip(a, b, strict=True))


# --- the GUI test -----------------------------------------------------------------------------------------


def open_board(name, show_sidebar=True):
    """Timer steps (``yield from``) that load the board sample as image ``name`` into the Image Editor, fit
    it to the view and pick the marking tool. Returns (tool module, overlay module, image, editor)."""
    tool = installed("kanatani_addon.blender.tool")
    overlay = installed("kanatani_addon.blender.overlay")
    yield 1.0
    path = os.path.join(ROOT, "samples", "board", "board.png")
    image = bpy.data.images.load(path, check_existing=False)
    image.name = name
    editor = Editor(image)
    if not show_sidebar:
        editor.space.show_region_ui = False
    yield 0.5
    with editor.override():
        bpy.ops.image.view_all(fit_view=True)
        bpy.ops.wm.tool_set_by_id(name=tool.TOOL_ID, space_type="IMAGE_EDITOR")
    yield 0.8
    return tool, overlay, image, editor


def gui_test():
    tool, overlay, image, editor = yield from open_board("gui_board")
    with editor.override():
        check("the marking tool is active", tool.tool_is_active(bpy.context))
    pointer = Pointer(editor)
    REPORT["pixel_size"] = editor.transform().pixel_size
    REPORT["window"] = [editor.window.width, editor.window.height]

    # the screen mapping: Blender sees the pointer on the region pixel it was sent to
    (sx, sy), (rx, ry) = editor.screen_of(640.0, 480.0)
    yield from xdotool(f"xdotool mousemove {sx - 20} {sy - 20} sleep 0.1 mousemove {sx} {sy}")
    yield from until(
        lambda: tool.session.mouse_region is not None and tuple(tool.session.mouse_region) == (rx, ry)
    )
    seen = tool.session.mouse_region
    check(
        "the pointer lands on the region pixel it was sent to",
        seen is not None and tuple(seen) == (rx, ry),
        sent=[rx, ry],
        seen=list(seen) if seen else None,
    )
    away = (sx + 200, sy + 300)  # a place on the image with no mark near it

    # three lines: two in the X set, then a Y set and one line in it
    plan = [
        ((300.0, 300.0), (900.0, 250.0)),
        ((300.0, 600.0), (900.0, 660.0)),
        ((1000.0, 200.0), (1080.0, 820.0)),
    ]
    expected = []
    for k, (a, b) in enumerate(plan):
        if k == 2:
            with editor.override():
                bpy.ops.kanatani.add_line_set(image_name=image.name, axis="Y")
        (sa, ra), (sb, rb) = editor.screen_of(*a), editor.screen_of(*b)
        yield from pointer.drag(sa, sb)
        expected.append((editor.image_of_region(*ra) + editor.image_of_region(*rb), a + b))
    stored = lines_of(image)
    REPORT["lines_after_drawing"] = stored
    check(
        "three drags stored three lines in the right sets",
        [len(s) for s in stored] == [2, 1],
        counts=[len(s) for s in stored],
    )
    flat = [ln for s in stored for ln in s]
    if len(flat) == 3:
        for k, ((exact, intended), got) in enumerate(zip(expected, flat, strict=True)):
            check(
                f"line {k + 1} is stored where the pointer was (1e-3 px)",
                near(got, exact, 1e-3),
                stored=list(got),
                expected=list(exact),
            )
            check(
                f"line {k + 1} is within 1 px of the intended image points",
                near(got, intended, 1.0),
                stored=list(got),
                intended=list(intended),
            )
    check("the axes of the sets", [s.axis for s in image.kanatani.line_sets] == ["X", "Y"])
    if len(flat) != 3:
        return

    # screenshot with the overlay, then check the colours under the lines
    yield from pointer.move(away)
    editor.redraw()
    yield 0.5
    shot = os.path.join(ARGS.out, "lines.png")
    yield from screenshot(shot)
    pixels = read_png(shot)
    for k, axis in ((0, "X"), (2, "Y")):
        x1, y1, x2, y2 = flat[k]
        (px, py), _ = editor.screen_of(0.5 * (x1 + x2), 0.5 * (y1 + y2))
        want = installed("kanatani_addon.ui.overlay").AXIS_COLORS[axis][:3]
        # the line is 2.5 px wide and anti-aliased: its core is one of the 3 x 3 pixels around the point
        patch = pixels[py - 1 : py + 2, px - 1 : px + 2].reshape(-1, 3)
        best = min(patch, key=lambda c: max(abs(u - v) for u, v in zip(c, want, strict=True)))
        rgb = [float(v) for v in best]
        check(
            f"the {axis} line is drawn in the {axis} axis colour on screen",
            max(abs(u - v) for u, v in zip(rgb, want, strict=True)) < 0.08,
            rgb=rgb,
            want=list(want),
        )
    check("the overlay drew without errors", overlay.draw_errors == [], errors=list(overlay.draw_errors))

    # drag the end of line 1 by (+40, +30) screen px, grabbing it 2 px off the handle
    x1, y1, x2, y2 = flat[0]
    se, _ = editor.screen_of(x2, y2)
    start, stop = (se[0] + 2, se[1] + 1), (se[0] + 42, se[1] + 31)
    yield from pointer.drag(start, stop)
    i0, i1 = editor.image_of_region(*pointer.region(start)), editor.image_of_region(*pointer.region(stop))
    want = (x1, y1, x2 + i1[0] - i0[0], y2 + i1[1] - i0[1])
    got = lines_of(image)[0][0]
    check(
        "dragging a handle moves that endpoint by the mouse motion",
        near(got, want, 2e-3) and len(lines_of(image)[0]) == 2,
        stored=list(got),
        expected=list(want),
    )

    # Shift: precise mode; with the tool's Precision set to 0.25 in its settings, 100 screen px of mouse
    # motion with Shift held move the end by 25
    image.kanatani.active_set_index = 1  # editing line 1 made the X set active; draw into Y again
    with editor.override():
        tool.tool_options(bpy.context).precise_factor = 0.25
    sa, ra = editor.screen_of(1150.0, 300.0)
    sb = (sa[0] + 100, sa[1])
    yield from pointer.move(sa)
    yield from pointer.press()
    yield from pointer.hold("shift", True, lambda: tool.session.tool.preview(tool.image_marks(image)).precise)
    yield from pointer.glide(sa, sb, steps=10)
    yield from pointer.hold(
        "shift", False, lambda: not tool.session.tool.preview(tool.image_marks(image)).precise
    )
    yield from pointer.release()
    got = lines_of(image)[1][-1] if len(lines_of(image)[1]) == 2 else None
    p1, p2 = editor.image_of_region(*ra), editor.image_of_region(ra[0] + 100 * 0.25, ra[1])
    check(
        "Shift scales the motion by the tool's Precision, 0.25 (sub-pixel placement)",
        got is not None and near(got, p1 + p2, 2e-3),
        stored=list(got) if got else None,
        expected=list(p1 + p2),
    )

    # Esc cancels a drag in progress
    before = lines_of(image)
    (sa, _), (sb, _) = editor.screen_of(200.0, 800.0), editor.screen_of(500.0, 850.0)
    yield from pointer.move(sa)
    yield from pointer.press()
    yield from pointer.glide(sa, sb)
    yield from pointer.key("Escape", lambda: not tool.session.tool.dragging)
    yield from xdotool("xdotool mouseup 1")
    yield 0.3
    check("Esc cancels the drag", lines_of(image) == before)

    def counts():
        return [len(s) for s in lines_of(image)]

    # Ctrl-click on line 2 of the X set deletes it; X over the precise line deletes that one
    x1, y1, x2, y2 = lines_of(image)[0][1]
    sm, _ = editor.screen_of(0.5 * (x1 + x2), 0.5 * (y1 + y2))
    yield from pointer.click(sm, "ctrl", lambda: counts() == [1, 2])
    check("Ctrl-click deletes the line under the cursor", counts() == [1, 2], counts=counts())
    x1, y1, x2, y2 = lines_of(image)[1][1]
    sm, _ = editor.screen_of(0.5 * (x1 + x2), 0.5 * (y1 + y2))
    yield from pointer.move(sm)
    yield from pointer.key("x", lambda: counts() == [1, 1])
    check("X deletes the hovered line", counts() == [1, 1], counts=counts())

    # Ctrl+Z undoes exactly one edit: the deleted line comes back
    yield from pointer.move(away)

    def undone():
        return [len(s.lines) for s in bpy.data.images["gui_board"].kanatani.line_sets] == [1, 2]

    yield from pointer.key("ctrl+z", undone)
    image = editor.image = bpy.data.images["gui_board"]  # undo reloads the data-block
    check("Ctrl+Z brings back the last deleted line, and only it", counts() == [1, 2], counts=counts())

    # the loupe follows the hovering tool: over the middle of a plain board square it shows the same grey
    # as the view (the texture is colour-managed like the editor's own image)
    hover, (mx, my) = editor.screen_of(466.0, 449.0)
    yield from pointer.move(hover)
    editor.redraw()
    yield 0.4
    shot = os.path.join(ARGS.out, "loupe.png")
    yield from screenshot(shot)
    check("the loupe drew without errors", overlay.draw_errors == [], errors=list(overlay.draw_errors))
    ui_scale = bpy.context.preferences.system.ui_scale
    with editor.override():
        zoom = tool.tool_options(bpy.context).loupe_zoom * editor.transform().sx  # loupe px per image px
    gap, size = 28.0 * ui_scale, 150.0 * ui_scale  # the loupe's placement (overlay._draw_loupe)
    centre = (mx + gap + size / 2.0, my + gap + size / 2.0)
    probe = (round(centre[0] + 30), round(centre[1] + 30))  # clear of the crosshair
    region = editor.region
    loupe_px = read_png(shot)[editor.window.height - 1 - (region.y + probe[1]), region.x + probe[0]]
    cursor = tool.session.tool.preview(tool.image_marks(image)).cursor
    (vx, vy), _ = editor.screen_of(
        cursor[0] + (probe[0] - centre[0]) / zoom, cursor[1] - (probe[1] - centre[1]) / zoom
    )
    view_px = read_png(shot)[vy, vx]
    difference = max(abs(float(a) - float(b)) for a, b in zip(loupe_px, view_px, strict=True))
    check(
        "the loupe shows the image's own colours",
        difference < 0.06,
        loupe=[float(v) for v in loupe_px],
        view=[float(v) for v in view_px],
    )

    # grid mode: click the nine board points of the sample in order
    with open(os.path.join(ROOT, "samples", "board", "board.problem.json"), encoding="utf-8") as fh:
        truth_points = json.load(fh)["grid"]["points"]
    with open(os.path.join(ROOT, "samples", "board", "truth.json"), encoding="utf-8") as fh:
        truth_f = json.load(fh)["focal_px"]
    image.kanatani.mode = "GRID"
    yield 0.3
    exact = []
    for k, (x, y) in enumerate(truth_points):
        s, r = editor.screen_of(x, y)
        exact.append(editor.image_of_region(*r))
        yield from pointer.move(s)
        yield from pointer.press()
        yield from pointer.release()
        yield from until(lambda k=k: image.kanatani.grid_points[k].is_set)
    got = [tuple(p.co) if p.is_set else None for p in image.kanatani.grid_points]
    check(
        "nine clicks placed P1..P9 in order, where the pointer was",
        all(g is not None and near(g, e, 2e-3) for g, e in zip(got, exact, strict=True)),
        stored=[list(g) if g else None for g in got],
    )
    check(
        "the grid points are within 1 px of the board's corners",
        all(g is not None and near(g, t, 1.0) for g, t in zip(got, truth_points, strict=True)),
    )
    result = json.loads(image.kanatani.result_json) if image.kanatani.result_json else {}
    f = result.get("focal_px")
    check(
        "the live solve finds the focal length (within 3 %)",
        f is not None and abs(f / truth_f - 1) < 0.03,
        focal_px=f,
        truth=truth_f,
        error=image.kanatani.error,
    )
    yield from pointer.move((sx + 300, sy + 250))
    editor.redraw()
    yield 0.5
    yield from screenshot(os.path.join(ARGS.out, "grid.png"))
    check("the grid overlay drew without errors", overlay.draw_errors == [], errors=list(overlay.draw_errors))
    check("Blender confirmed every pointer step", not pointer.stalls, stalls=pointer.stalls)
    REPORT["done"] = True


# --- README screenshots -----------------------------------------------------------------------------------


def gui_screenshots():
    tool = installed("kanatani_addon.blender.tool")
    overlay = installed("kanatani_addon.blender.overlay")
    yield 1.0
    editor = Editor(None)
    before = set(bpy.data.images.keys())
    folder, _, stem = ARGS.sample.partition("/")
    repository_only = os.path.join(ROOT, "samples", folder, stem + ".png")
    with editor.override():
        if folder == "opencv_chessboard" and os.path.isfile(repository_only):
            # not in the zip (Apache-2.0, samples/README.md): the repository's photo and marks
            photo = bpy.data.images.load(repository_only, check_existing=True)
            photo.pack()
            editor.space.image = photo  # import_marks works on the photo the editor shows
            problem = os.path.join(ROOT, "samples", folder, stem + ".problem.json")
            res = bpy.ops.kanatani.import_marks(image_name=photo.name, filepath=problem)
        else:
            res = bpy.ops.kanatani.load_sample(sample=ARGS.sample)
    new = [n for n in bpy.data.images.keys() if n not in before]
    if res != {"FINISHED"} or not new:
        REPORT["errors"].append(f"could not load the sample {ARGS.sample}")
        return
    image = bpy.data.images[new[0]]
    editor.image = image
    editor.space.image = image
    yield 0.5
    with editor.override():
        bpy.ops.kanatani.solve(image_name=image.name)
        bpy.ops.image.view_all(fit_view=True)
        bpy.ops.wm.tool_set_by_id(name=tool.TOOL_ID, space_type="IMAGE_EDITOR")
    editor.sidebar.active_panel_category = "Calibrate"
    yield 0.8
    # first the image alone (no sidebar), fitted to the editor, with the tool hovering near the left end of
    # the last line: its handle lights up and the loupe shows it magnified
    editor.space.show_region_ui = False
    yield 0.3
    with editor.override():
        bpy.ops.image.view_all(fit_view=True)
    yield 0.5
    pointer = Pointer(editor)
    line = image.kanatani.line_sets[-1].lines[-1]
    end = min((tuple(line.p1), tuple(line.p2)), key=lambda p: p[0])
    s, _ = editor.screen_of(end[0] + 2.0, end[1] + 1.5)
    yield from pointer.move(s)
    editor.redraw()
    yield 0.6
    screen = os.path.join(ARGS.out, "screen.png")
    yield from screenshot(screen)
    height = editor.window.height
    region = editor.region
    # X11 crops (width, height, left, top)
    view = (region.width, region.height, region.x, height - region.y - region.height)
    # then the Calibrate tab, scrolled down to the result with the mouse wheel
    editor.space.show_region_ui = True
    yield 0.5
    ui = editor.sidebar
    ui.active_panel_category = "Calibrate"
    yield 0.5
    inside = (ui.x + 10, height - ui.y - 40)  # over the labels near the bottom, not over a list
    yield from pointer.move(inside)
    yield from xdotool(f"xdotool click --repeat {ARGS.panel_scroll} --delay 60 5")
    yield 0.8
    side = (ui.width, ui.height, ui.x, height - ui.y - ui.height)
    REPORT["crops"] = {"view": view, "sidebar": side}
    scrolled = os.path.join(ARGS.out, "screen_panel.png")
    yield from screenshot(scrolled)
    if ARGS.images:
        os.makedirs(ARGS.images, exist_ok=True)
        jobs = [(screen, view, "overlay.png", "900x>"), (scrolled, side, "panel.png", "100%")]
        for source, (w, h, x, y), name, size in jobs:
            target = os.path.join(ARGS.images, name)
            proc = subprocess.Popen(
                [
                    "convert",
                    source,
                    "-crop",
                    f"{w}x{h}+{x}+{y}",
                    "+repage",
                    "-resize",
                    size,
                    "-strip",
                    "-dither",
                    "None",
                    "-colors",
                    "256",
                    f"PNG8:{target}",
                ]
            )
            while proc.poll() is None:
                yield 0.1
            check(
                f"wrote {name}",
                proc.returncode == 0 and os.path.isfile(target),
                bytes=os.path.getsize(target) if os.path.isfile(target) else None,
            )
    REPORT["image"] = image.name
    REPORT["result"] = json.loads(image.kanatani.result_json) if image.kanatani.result_json else None
    check("the overlay drew without errors", overlay.draw_errors == [], errors=list(overlay.draw_errors))
    REPORT["done"] = True


# --- drawing goes where it is meant (issue 11) ------------------------------------------------------------


def gui_sets():
    """A drag that starts 5 screen px from another set's line end draws a new line in the active set and
    leaves that line alone; the keys 1 / 2 / 3 pick the X / Y / Z set, also in the middle of a drag; a
    screenshot of the sidebar at its default width (the panel texts wrapped)."""
    tool, overlay, image, editor = yield from open_board("gui_sets")
    pointer = Pointer(editor)
    REPORT["pixel_size"] = editor.transform().pixel_size
    settings = image.kanatani

    # an X line, then a Y set (active)
    (sa, _), (sb, _) = editor.screen_of(300.0, 300.0), editor.screen_of(900.0, 260.0)
    yield from pointer.drag(sa, sb)
    with editor.override():
        bpy.ops.kanatani.add_line_set(image_name=image.name, axis="Y")
    yield 0.3
    x_line = lines_of(image)[0][0] if lines_of(image) and lines_of(image)[0] else None
    check("an X line and an active Y set", x_line is not None and settings.active_set_index == 1)
    if x_line is None:
        return
    # start 5 screen px below the X line's end (the handle is drawn 4 px wide), drag down
    end, _ = editor.screen_of(x_line[2], x_line[3])
    start, stop = (end[0], end[1] + 5), (end[0] + 30, end[1] + 300)
    yield from pointer.drag(start, stop)
    stored = lines_of(image)
    check(
        "a drag 5 screen px from the X line's end draws a new Y line",
        [len(ln) for ln in stored] == [1, 1] and settings.active_set_index == 1,
        counts=[len(ln) for ln in stored],
        active=settings.active_set_index,
    )
    check("the X line is untouched", stored[0][0] == x_line, stored=list(stored[0][0]), before=list(x_line))
    # on the handle (2 px off its centre) the press still grabs it, and the Y set stays active
    start, stop = (end[0] + 2, end[1] - 1), (end[0] + 22, end[1] + 14)
    yield from pointer.drag(start, stop)
    stored = lines_of(image)
    check(
        "a press on the handle moves the X line's end; Y stays the active set",
        [len(ln) for ln in stored] == [1, 1] and stored[0][0] != x_line and settings.active_set_index == 1,
        counts=[len(ln) for ln in stored],
        active=settings.active_set_index,
    )

    # the keys: 1 picks X, 3 makes and picks a Z set, and 2 in the middle of a drag sends that line to Y
    away, _ = editor.screen_of(640.0, 700.0)
    yield from pointer.move(away)
    yield from pointer.key("1", lambda: settings.active_set_index == 0)
    check("key 1 picks the X set", settings.active_set_index == 0, active=settings.active_set_index)
    yield from pointer.key("3", lambda: len(settings.line_sets) == 3 and settings.active_set_index == 2)
    check(
        "key 3 makes a Z set and picks it",
        [s.axis for s in settings.line_sets] == ["X", "Y", "Z"] and settings.active_set_index == 2,
        axes=[s.axis for s in settings.line_sets],
        active=settings.active_set_index,
    )
    (sa, _), (sb, _) = editor.screen_of(200.0, 800.0), editor.screen_of(600.0, 900.0)
    yield from pointer.move(sa)
    yield from pointer.press()
    yield from pointer.glide(sa, (sa[0] + 80, sa[1] + 20))
    yield from pointer.key("2", lambda: tool.session.tool.preview(tool.image_marks(image)).set_index == 1)
    yield from pointer.glide((sa[0] + 80, sa[1] + 20), sb)
    yield from pointer.release()
    counts = [len(ln) for ln in lines_of(image)]
    check(
        "key 2 during a drag sends the line to the Y set",
        counts == [1, 2, 0] and settings.active_set_index == 1,
        counts=counts,
        active=settings.active_set_index,
    )
    # the receiving set is named next to the cursor: the hint names it too
    with editor.override():
        hint = tool.session.tool.hint(tool.image_marks(image))
    check("the hint names the receiving set", "add a line to 'Y lines' (Y" in hint, hint=hint)
    check("the overlay drew without errors", overlay.draw_errors == [], errors=list(overlay.draw_errors))

    # the sidebar at its default width, with a solved three-set sample (long warnings)
    editor.space.show_region_ui = True
    before = set(bpy.data.images.keys())
    with editor.override():
        bpy.ops.kanatani.load_sample(sample=ARGS.sample)
    new = [n for n in bpy.data.images.keys() if n not in before]
    if new:
        editor.image = bpy.data.images[new[0]]
        editor.space.image = editor.image
        with editor.override():
            bpy.ops.kanatani.solve(image_name=editor.image.name)
            bpy.ops.image.view_all(fit_view=True)
    ui = editor.sidebar
    ui.active_panel_category = "Calibrate"
    yield 0.8
    height = editor.window.height
    crop = f"{ui.width}x{ui.height}+{ui.x}+{height - ui.y - ui.height}"
    REPORT["sidebar"] = {"width": ui.width, "ui_scale": bpy.context.preferences.system.ui_scale}
    inside = (ui.x + 10, height - ui.y - 40)
    # (over the sidebar the tool sees no motion: no confirmation to wait for)
    yield from xdotool(f"xdotool mousemove {inside[0]} {inside[1]}")
    for name, scroll in (("sidebar_top", 0), ("sidebar_result", 4 * ARGS.panel_scroll)):
        if scroll:
            yield from xdotool(f"xdotool click --repeat {scroll} --delay 60 5")
            yield 0.8
        full = os.path.join(ARGS.out, f"{name}_screen.png")
        yield from screenshot(full)
        proc = subprocess.Popen(
            ["convert", full, "-crop", crop, "+repage", os.path.join(ARGS.out, f"{name}.png")]
        )
        while proc.poll() is None:
            yield 0.1
    check("Blender confirmed every pointer step", not pointer.stalls, stalls=pointer.stalls)
    REPORT["done"] = True


# --- the overlay's draw time (bench/overlay_timing.md) ----------------------------------------------------


def _synthetic_marks(image, per_set, snapped, rng):
    """``per_set`` lines in each of X, Y, Z on the board image, as lines of a camera with known geometry
    are not needed here: the draw callback's cost depends on what is drawn, not on where. With ``snapped``
    every line carries 120 edge points with residuals, as the snap stores them."""
    import numpy as np

    edge_marks = installed("kanatani_addon.blender.edge_marks")
    snap_ops = installed("kanatani_addon.blender.snap_ops")
    settings = image.kanatani
    settings.line_sets.clear()
    width, height = image.size
    vps = {
        "X": (-2.0 * width, 0.45 * height),
        "Y": (3.0 * width, 0.55 * height),
        "Z": (0.5 * width, -4.0 * height),
    }
    for axis, vp in vps.items():
        line_set = settings.line_sets.add()
        line_set.axis = axis
        line_set.name = f"{axis} lines"
        for _ in range(per_set):
            # a segment on a line through the vanishing point, inside the image
            c = np.array([rng.uniform(0.15, 0.85) * width, rng.uniform(0.15, 0.85) * height])
            d = c - np.array(vp)
            d /= np.linalg.norm(d)
            half = rng.uniform(0.1, 0.3) * min(width, height)
            p1, p2 = c - half * d, c + half * d
            line = line_set.lines.add()
            line.p1, line.p2 = p1.tolist(), p2.tolist()
            if snapped:
                t = np.linspace(0.0, 1.0, 120)[:, None]
                normal = np.array([-d[1], d[0]])
                res = rng.normal(scale=0.3, size=120)
                pts = p1 + t * (p2 - p1) + res[:, None] * normal
                edge_marks.set_edge_points(line, pts, endpoints=[*p1, *p2], kind="step")
                snap = line.edge_snap
                snap.segment = snap_ops._line_segment(line)
                snap.kind = "step"
                snap.data = json.dumps(
                    {"edge_points": pts.tolist(), "residuals": res.tolist(), "endpoints": [*p1, *p2]}
                )
                snap.is_snapped = True


def _timed(overlay):
    """Empty the draw callback's timing lists and counters (before a timed stretch)."""
    for kept in (overlay.timings, overlay.gl_timings, overlay.cpu_timings, overlay.gl_cpu_timings):
        del kept[:]
    del overlay.build_timings[:]
    overlay.frame_counts.update(built=0, reused=0)


def _timed_result(overlay):
    """(callback times, counts) of the frames drawn since _timed: how many were built and drawn from the
    cache, the callback's time without its batch.draw calls (software GL rasterises inside them), and the
    parts of the frames built (build_overlay, pack, gpu batches) by layer."""
    counts = dict(overlay.frame_counts)
    counts["without_batch_draw"] = _stats(
        [t - g for t, g in zip(overlay.timings, overlay.gl_timings, strict=False)]
    )
    # the same in CPU time of Blender's main thread: without the moments it waited for a core
    counts["cpu_without_batch_draw"] = _stats(
        [t - g for t, g in zip(overlay.cpu_timings, overlay.gl_cpu_timings, strict=False)]
    )
    parts = {}
    for layer, built, packed, batched in overlay.build_timings:
        entry = parts.setdefault(layer, {"build": [], "pack": [], "gpu_batches": []})
        entry["build"].append(built)
        entry["pack"].append(packed)
        entry["gpu_batches"].append(batched)
    counts["built_parts"] = {
        layer: {name: _stats(values) for name, values in entry.items()} for layer, entry in parts.items()
    }
    return list(overlay.timings), counts


def _timed_glide(editor, pointer, overlay, a, b, steps):
    """Move the pointer from a to b in ``steps`` hops (the loupe follows); the draw callback's times and
    how many frames were built and drawn from the cache."""
    _timed(overlay)
    yield from pointer.glide(a, b, steps=steps)
    yield 0.3
    return _timed_result(overlay)


def _timed_view_steps(editor, overlay, steps):
    """Pan and zoom the view a little at every step, the pointer still: every frame has a new view."""
    _timed(overlay)
    for k in range(steps):
        with editor.override():
            if k % 2:
                bpy.ops.image.view_pan(offset=(3.0, 2.0))
            else:
                bpy.ops.image.view_zoom(factor=1.02 if k % 4 == 0 else 1.0 / 1.02)
        editor.redraw()
        yield 0.05
    yield 0.3
    return _timed_result(overlay)


def _stats(times):
    import numpy as np

    t = np.sort(np.asarray(times)) * 1e3
    if not len(t):
        return None
    return {
        "frames": int(len(t)),
        "median_ms": float(np.median(t)),
        "p90_ms": float(t[int(0.9 * (len(t) - 1))]),
        "max_ms": float(t[-1]),
    }


def gui_bench():
    """The draw callback's Python time in the real GUI: 30 snapped lines with edge points shown and a lens,
    and 300 lines; while the pointer moves over the image with the tool and the loupe (cached frames),
    while it drags a line's end (the marks change at every frame), while the view pans and zooms, and
    with every frame built from nothing (all caches emptied before each redraw: a new result)."""
    import numpy as np

    tool, overlay, image, editor = yield from open_board("gui_bench", show_sidebar=False)
    pointer = Pointer(editor)
    rng = np.random.default_rng(11)
    REPORT["bench"] = {}
    cases = (("30 snapped lines, edge points, lens", 10, True, -0.05), ("300 lines", 100, False, 0.0))
    REPORT["bench_meta"] = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "commit": ARGS.commit,  # no git inside the real Blender's chroot: the caller says
        "load_average": list(os.getloadavg()),
        "blender": bpy.app.version_string,
        # 0: llvmpipe rasterises inside the draw calls instead of in threads competing for the cores
        "lp_num_threads": os.environ.get("LP_NUM_THREADS"),
    }
    for name, per_set, snapped, k1 in cases:
        settings = image.kanatani
        settings.live_solve = False
        _synthetic_marks(image, per_set, snapped, rng)
        settings.lens_k1 = k1
        image.kanatani_snap.show_edge_points = snapped
        with editor.override():
            bpy.ops.kanatani.solve(image_name=image.name)
            bpy.ops.image.view_all(fit_view=True)
        editor.redraw()
        yield 0.5
        (sa, _), (sb, _) = editor.screen_of(200.0, 200.0), editor.screen_of(1100.0, 800.0)
        yield from pointer.move(sa)
        cached, counts_moving = yield from _timed_glide(editor, pointer, overlay, sa, sb, 60)
        yield from screenshot(os.path.join(ARGS.out, f"bench_{per_set * 3}_lines.png"))
        batches = [entry[1].batch_count for entry in overlay._frames.values()]
        batches += [entry[1].batch_count for entry in overlay._edge_frames.values()]

        # a drag of a line's end: press on the handle, glide, then Esc (the line stays as it was)
        line = settings.line_sets[1].lines[0]
        (ha, _) = editor.screen_of(*line.p2)
        hb = (ha[0] + 90, ha[1] - 60)
        yield from pointer.move(ha)
        yield from pointer.press()
        profile = None
        if ARGS.profile:
            import cProfile

            profile = cProfile.Profile()
            profile.enable()
        dragged, counts_drag = yield from _timed_glide(editor, pointer, overlay, ha, hb, 100)
        if profile is not None:
            import pstats

            profile.disable()
            with open(os.path.join(ARGS.out, f"drag_{per_set * 3}.txt"), "w", encoding="utf-8") as fh:
                pstats.Stats(profile, stream=fh).sort_stats("tottime").print_stats(40)
        yield from pointer.key("Escape", lambda: not tool.session.tool.dragging)
        yield from xdotool("xdotool mouseup 1")
        yield 0.3
        yield from pointer.move(sa)

        viewed, counts_view = yield from _timed_view_steps(editor, overlay, 40)
        with editor.override():
            bpy.ops.image.view_all(fit_view=True)
        editor.redraw()
        yield 0.3

        # every frame built from nothing: empty the frame caches and the overlay's cache before each redraw
        def clearing():
            overlay._frames.clear()
            overlay._edge_frames.clear()
            overlay._cache.clear()
            return 0.0 if clearing.on else None

        clearing.on = True
        bpy.app.timers.register(clearing, first_interval=0.0)
        rebuilt, counts_rebuilt = yield from _timed_glide(editor, pointer, overlay, sb, sa, 60)
        clearing.on = False
        yield 0.2
        # before issue 11: the overlay built at every redraw, one batch per run of one colour
        overlay.legacy_drawing = True
        legacy, _ = yield from _timed_glide(editor, pointer, overlay, sa, sb, 60)
        overlay.legacy_drawing = False
        REPORT["bench"][name] = {
            "moving": _stats(cached),
            "moving_frames": counts_moving,
            "drag": _stats(dragged),
            "drag_frames": counts_drag,
            "view": _stats(viewed),
            "view_frames": counts_view,
            "rebuilt": _stats(rebuilt),
            "rebuilt_frames": counts_rebuilt,
            "before": _stats(legacy),
            "batches": batches,
            "lines": sum(len(s.lines) for s in settings.line_sets),
            "edge_points": sum(len(ln.edge_points) for s in settings.line_sets for ln in s.lines),
            "solved": bool(settings.result_json),
            "error": settings.error,
        }
        check(
            f"bench: {name} measured",
            bool(cached) and bool(rebuilt) and bool(dragged) and bool(viewed),
            **REPORT["bench"][name],
        )
    check("the pointer steps were confirmed", not pointer.stalls, stalls=pointer.stalls)
    check("the overlay drew without errors", overlay.draw_errors == [], errors=list(overlay.draw_errors))
    if ARGS.bench_json:
        with open(ARGS.bench_json, "w", encoding="utf-8") as fh:
            json.dump({"meta": REPORT["bench_meta"], "scenes": REPORT["bench"]}, fh, indent=1)
    REPORT["done"] = True


# --- driver -----------------------------------------------------------------------------------------------


def run_steps(steps):
    started = time.monotonic()

    def tick():
        if time.monotonic() - started > WATCHDOG_S:
            REPORT["errors"].append(f"the session took more than {WATCHDOG_S:.0f} s")
            quit_blender()
            return None
        try:
            return next(steps)
        except StopIteration:
            quit_blender()
            return None
        except Exception:  # noqa: BLE001 - report everything, then quit: Blender must never stay open
            REPORT["errors"].append(traceback.format_exc())
            print(traceback.format_exc(), flush=True)
            quit_blender()
            return None

    bpy.app.timers.register(tick, first_interval=0.5)


if ARGS.mode == "prepare":
    prepare()
elif MODULE not in bpy.context.preferences.addons:
    REPORT["errors"].append("the extension is not enabled; run the prepare mode first")
    bpy.app.timers.register(lambda: quit_blender(), first_interval=0.5)
else:
    run_steps({"test": gui_test, "sets": gui_sets, "bench": gui_bench}.get(ARGS.mode, gui_screenshots)())
