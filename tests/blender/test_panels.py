# SPDX-License-Identifier: GPL-3.0-or-later
"""The sidebar panels' poll() and draw() against a recording layout stub.

The stub checks every call the way Blender would: property names exist on their data, operators exist and
get only properties they have (with valid enum values), menus and UI lists are registered, icons are real
icon names, and keyword arguments are parameters of the UILayout function. It records labels so the tests
can read what the user would see.
"""

import json
from types import SimpleNamespace

import bpy
import pytest
from blender_test_support import installed, load_sample, marks_snapshot

_UILAYOUT = bpy.types.UILayout.bl_rna
ICONS = set(_UILAYOUT.functions["label"].parameters["icon"].enum_items.keys())
LAYOUT_ATTRIBUTES = set(_UILAYOUT.properties.keys())


def _check_kwargs(function, kwargs):
    params = set(_UILAYOUT.functions[function].parameters.keys())
    unknown = set(kwargs) - params
    assert not unknown, f"UILayout.{function}() has no parameter(s) {unknown}"
    if "icon" in kwargs:
        assert kwargs["icon"] in ICONS, f"unknown icon {kwargs['icon']!r}"


class OperatorProperties:
    def __init__(self, idname, log):
        module, name = idname.split(".")
        self.__dict__["_rna"] = getattr(getattr(bpy.ops, module), name).get_rna_type()
        self.__dict__["_log"] = log
        self.__dict__["_idname"] = idname

    def __setattr__(self, key, value):
        props = self._rna.properties
        assert key in props, f"{self._idname} has no property {key!r}"
        prop = props[key]
        if prop.type == "ENUM":
            assert value in prop.enum_items.keys(), f"{self._idname}.{key} = {value!r} is not a valid item"
        self._log.append(("opprop", self._idname, key, value))


class Layout:
    """Records what a panel draws and checks it like Blender's UILayout would."""

    def __init__(self, log=None):
        self.__dict__["log"] = [] if log is None else log

    def __setattr__(self, key, value):
        assert key in LAYOUT_ATTRIBUTES, f"UILayout has no attribute {key!r}"
        self.log.append(("set", key, value))

    def _child(self, kind, kwargs):
        _check_kwargs(kind, kwargs)
        self.log.append((kind,))
        return Layout(self.log)

    def row(self, **kw):
        return self._child("row", kw)

    def column(self, **kw):
        return self._child("column", kw)

    def box(self, **kw):
        return self._child("box", kw)

    def split(self, **kw):
        return self._child("split", kw)

    def separator(self, **kw):
        _check_kwargs("separator", kw)

    def label(self, **kw):
        _check_kwargs("label", kw)
        self.log.append(("label", kw.get("text", "")))

    def prop(self, data, name, **kw):
        _check_kwargs("prop", kw)
        assert name in data.bl_rna.properties, f"{data!r} has no property {name!r}"
        self.log.append(("prop", type(data).__name__, name))

    def prop_search(self, data, name, search_data, search_name, **kw):
        _check_kwargs("prop_search", kw)
        assert name in data.bl_rna.properties, name
        assert search_name in search_data.bl_rna.properties, search_name
        self.log.append(("prop_search", name, search_name))

    def operator(self, idname, **kw):
        _check_kwargs("operator", kw)
        props = OperatorProperties(idname, self.log)
        self.log.append(("operator", idname, kw.get("text")))
        return props

    def menu(self, menu, **kw):
        _check_kwargs("menu", kw)
        assert hasattr(bpy.types, menu), f"menu {menu} is not registered"
        self.log.append(("menu", menu))

    def template_list(self, listtype, list_id, data, propname, active_data, active_propname, **kw):
        _check_kwargs("template_list", kw)
        assert hasattr(bpy.types, listtype), listtype
        assert propname in data.bl_rna.properties and active_propname in active_data.bl_rna.properties
        self.log.append(("template_list", listtype, propname))

    # what the user reads
    def labels(self):
        return [entry[1] for entry in self.log if entry[0] == "label"]

    def operators(self):
        return [entry[1] for entry in self.log if entry[0] == "operator"]

    def text(self):
        return "\n".join(self.labels())


def _context(image, space="IMAGE_EDITOR"):
    space_data = (
        SimpleNamespace(type=space, image=image) if space == "IMAGE_EDITOR" else SimpleNamespace(type=space)
    )
    return SimpleNamespace(
        space_data=space_data,
        scene=bpy.context.scene,
        window_manager=bpy.context.window_manager,
        preferences=bpy.context.preferences,
        area=None,
        region=None,
    )


def _draw(cls, context):
    layout = Layout()
    cls.draw(SimpleNamespace(layout=layout), context)
    return layout


@pytest.fixture
def panels(extension):
    return installed("kanatani_addon.blender.panels")


IMAGE_PANELS = (
    "KANATANI_PT_image",
    "KANATANI_PT_line_sets",
    "KANATANI_PT_grid",
    "KANATANI_PT_snap",
    "KANATANI_PT_reference",
    "KANATANI_PT_settings",
    "KANATANI_PT_result",
    "KANATANI_PT_camera",
    "KANATANI_PT_io",
    "KANATANI_PT_images",
)


def _shown(panels, context):
    """Panels whose poll passes, drawn; a dict name -> Layout."""
    out = {}
    for name in IMAGE_PANELS:
        cls = getattr(panels, name)
        if not hasattr(cls, "poll") or cls.poll(context):
            out[name] = _draw(cls, context)
    return out


def test_no_image(scene, panels):
    shown = _shown(panels, _context(None))
    assert set(shown) == {"KANATANI_PT_image", "KANATANI_PT_images"}
    main = shown["KANATANI_PT_image"]
    assert ("menu", "KANATANI_MT_samples") in main.log
    assert "Open a photo" in main.text()
    assert "No calibrated images" in shown["KANATANI_PT_images"].text()
    menu = Layout()
    panels.KANATANI_MT_samples.draw(SimpleNamespace(layout=menu), _context(None))
    assert menu.operators().count("kanatani.load_sample") >= 3
    assert ("opprop", "kanatani.load_sample", "sample", "board") in menu.log


def test_line_sets_with_a_result(scene, panels):
    image = load_sample("board_lines")
    before = marks_snapshot(image)
    shown = _shown(panels, _context(image))
    assert "KANATANI_PT_grid" not in shown
    expected = {"KANATANI_PT_line_sets", "KANATANI_PT_snap", "KANATANI_PT_reference", "KANATANI_PT_result"}
    assert expected <= set(shown)
    main = shown["KANATANI_PT_image"]
    assert ("prop", "KANATANI_PG_image", "mode") in main.log
    assert "kanatani.solve" in main.operators()
    assert "board.png" in main.text() and "1280" in main.text()
    sets = shown["KANATANI_PT_line_sets"]
    assert ("template_list", "KANATANI_UL_line_sets", "line_sets") in sets.log
    assert {"kanatani.add_line_set", "kanatani.remove_line_set", "kanatani.remove_line"} <= set(
        sets.operators()
    )
    text = shown["KANATANI_PT_result"].text()
    for fragment in (
        "Focal length",
        "95%",
        "mm",
        "Field of view",
        "Camera  (",
        "Rotation",
        "Noise",
        "Principal point",
    ):
        assert fragment in text, fragment
    # two sets with an estimated focal length are perpendicular by construction: no check shown (issue 11)
    assert "X\u2013Y angle" not in text
    result = json.loads(image.kanatani.result_json)
    assert f"{result['focal_px']:.1f} px" in text
    assert "35.00 mm" in text  # 1244.44 px on the default 36 mm sensor
    reference = shown["KANATANI_PT_reference"]
    assert ("operator", "kanatani.mark_place_reference", "Place Origin") in reference.log
    assert ("operator", "kanatani.mark_place_reference", "Place Point") in reference.log
    places = [e[3] for e in reference.log if e[:3] == ("opprop", "kanatani.mark_place_reference", "which")]
    assert places == ["ORIGIN", "POINT"]
    assert ("prop", "KANATANI_PG_image", "reference_distance") in reference.log
    camera = shown["KANATANI_PT_camera"]
    assert ("opprop", "kanatani.apply_camera", "target", "SCENE") in camera.log
    io = shown["KANATANI_PT_io"]
    assert {"kanatani.import_marks", "kanatani.export_marks", "kanatani.clear_marks"} <= set(io.operators())
    assert marks_snapshot(image) == before  # draw() never writes


def test_ui_lists_draw_items(scene, panels):
    image = load_sample("board_lines")
    settings = image.kanatani
    layout = Layout()
    panels.KANATANI_UL_line_sets.draw_item(
        None, None, layout, settings, settings.line_sets[0], 0, settings, "active_set_index", 0
    )
    assert "3 lines" in layout.text()
    layout = Layout()
    line_set = settings.line_sets[0]
    panels.KANATANI_UL_lines.draw_item(
        None, None, layout, line_set, line_set.lines[0], 0, line_set, "active_line_index", 0
    )
    line = line_set.lines[0]
    length = ((line.p2[0] - line.p1[0]) ** 2 + (line.p2[1] - line.p1[1]) ** 2) ** 0.5
    assert f"{length:.0f} px" in layout.text()
    # the exclude toggle is on every row
    assert ("prop", "KANATANI_PG_line", "exclude") in layout.log


def test_edge_point_lines_say_so(scene, panels):
    image = load_sample("opencv_left11")
    settings = image.kanatani
    line_set = settings.line_sets[0]
    layout = Layout()
    panels.KANATANI_UL_lines.draw_item(
        None, None, layout, line_set, line_set.lines[0], 0, line_set, "active_line_index", 0
    )
    assert "9 pts" in layout.text()
    text = _shown(panels, _context(image))["KANATANI_PT_line_sets"].text()
    # the sentence in rows that fit the sidebar (text_rows: the region's width, measured with blf)
    assert "Fitted to 9 edge points (0.14 px RMS); moving an endpoint makes it a two-point line." in " ".join(
        text.split("\n")
    )
    assert "Fitted to 9 edge points" in text.split("\n")[1]
    bpy.ops.kanatani.move_endpoint(
        image_name=image.name, set_index=0, line_index=0, endpoint=0, co=(417.0, 61.0)
    )
    text = _shown(panels, _context(image))["KANATANI_PT_line_sets"].text()
    assert "edge points" not in text


def test_the_place_buttons_are_there_before_a_reference_is_chosen(scene, panels):
    image = bpy.data.images.new("photo", 640, 480)
    assert image.kanatani.reference == "NONE"
    reference = _draw(panels.KANATANI_PT_reference, _context(image))
    assert [e[2] for e in reference.log if e[:2] == ("operator", "kanatani.mark_place_reference")] == [
        "Place Origin",
        "Place Point",
    ]
    assert ("prop", "KANATANI_PG_image", "reference_origin") not in reference.log


def test_grid_mode_shows_the_numbering_and_the_next_point(scene, panels):
    image = bpy.data.images.new("photo", 1280, 960)
    image.kanatani.mode = "GRID"
    for co in ((300, 440), (500, 350)):
        bpy.ops.kanatani.set_grid_point(image_name=image.name, co=co)
    shown = _shown(panels, _context(image))
    assert "KANATANI_PT_line_sets" not in shown and "KANATANI_PT_reference" not in shown
    text = shown["KANATANI_PT_grid"].text()
    assert "P1  P2  P3\nP8  P9  P4\nP7  P6  P5" in text
    assert "Next: click P3" in text
    assert "P9  not marked" in text
    main = shown["KANATANI_PT_image"]
    # what is missing, in plain words (in rows that fit the sidebar)
    assert "P3, P4, P5, P6, P7, P8, P9 are not" in " ".join(main.text().split("\n"))
    assert ("set", "alert", False) in main.log  # still marking: information, not an alarm
    assert "Not solved yet" in shown["KANATANI_PT_result"].text()
    image = load_sample("board")
    shown = _shown(panels, _context(image))
    assert "All nine points are marked" in shown["KANATANI_PT_grid"].text()


def test_stale_result_and_missing_pixels(scene, panels):
    image = load_sample("board")
    image.kanatani.live_solve = False
    bpy.ops.kanatani.set_grid_point(image_name=image.name, index=0, co=(301.0, 440.0))
    assert "The marks changed" in _shown(panels, _context(image))["KANATANI_PT_result"].text()
    missing = bpy.data.images.new("missing", 4, 4)
    missing.source = "FILE"
    missing.filepath = "//nothing.png"
    missing.reload()
    assert "has no pixels" in _draw(panels.KANATANI_PT_image, _context(missing)).text()


def test_advice_in_plain_words(panels):
    result = {
        "focal_px": 1000.0,
        "focal_std_px": 92.0,
        "focal_source": "estimated",
        "image_size": [1000, 800],
        "principal_point": [500, 400],
        "orthogonality_deg": 93.5,
        "orthogonality_z": 4.2,
        "noise_px": 3.1,
        "camera_position": None,
        "vanishing_points": {
            "x": {"image_px": [25000.0, 300.0]},
            "y": {"image_px": None},
            "z": {"image_px": None},
        },
    }
    advice = panels.result_advice(result)
    assert advice[0] == (
        "The focal length is poorly determined (\u00b118%): the vanishing points are far "
        "outside "
        "the image; tilt the board more or mark longer lines."
    )
    assert any("not perpendicular" in a and "4.2 standard deviations" in a for a in advice)
    assert any("noise 3.1 px" in a for a in advice)
    assert any("distance to the scene is unknown" in a for a in advice)
    good = dict(result, focal_std_px=5.0, orthogonality_z=0.5, noise_px=0.3, camera_position=[1, 2, 3])
    assert panels.result_advice(good) == []
    near = dict(
        result, vanishing_points={"x": {"image_px": [1500.0, 300.0]}, "y": {"image_px": [-800.0, 350.0]}}
    )
    assert "mark more lines" in panels.result_advice(near)[0]


def test_two_sets_have_no_orthogonality_check_and_one_scale_warning(panels):
    # issue 11: with two sets and an estimated f, Eq. 17 makes them perpendicular: 90 degrees proves nothing
    two = {
        "mode": "lines",
        "focal_px": 1000.0,
        "focal_std_px": 5.0,
        "focal_source": "estimated",
        "image_size": [1000, 800],
        "orthogonality_deg": 90.0,
        "orthogonality_z": 4.0,
        "camera_position": None,
        "vanishing_points": {"x": {"image_px": [2000.0, 300.0]}, "y": {"image_px": [-900.0, 350.0]}},
        "warnings": [
            "No scale is given, so the camera is placed at distance 10 from the origin; add a scale."
        ],
    }
    assert not panels.orthogonality_is_checked(two)
    assert panels.result_advice(two) == []  # neither the angle nor a second scale sentence
    assert panels.orthogonality_is_checked(dict(two, focal_source="given"))
    assert panels.orthogonality_is_checked(dict(two, vanishing_points={"x": {}, "y": {}, "z": {}}))
    assert panels.orthogonality_is_checked({"mode": "grid"})
    assert any("distance to the scene" in a for a in panels.result_advice(dict(two, warnings=[])))


def test_several_images_fusion_and_motion(scene, panels):
    a = load_sample("opencv_left01")
    b = load_sample("opencv_left02")
    context = _context(a)
    layout = _draw(panels.KANATANI_PT_images, context)
    assert f"{a.name}: " in layout.text() and f"{b.name}: " in layout.text()
    assert "kanatani.fuse_focal" in layout.operators()
    assert ("prop_search", "kanatani_motion_a", "images") in layout.log
    assert bpy.ops.kanatani.fuse_focal() == {"FINISHED"}
    assert bpy.ops.kanatani.relative_motion(image_a=a.name, image_b=b.name) == {"FINISHED"}
    text = _draw(panels.KANATANI_PT_images, context).text()
    fused = json.loads(bpy.context.window_manager.kanatani_fused_json)
    equation = installed("kanatani_addon.blender.operators").fused_uncertainty(fused)["equation"]
    assert "Fused f" in text and f"\u221aV, {equation})" in text
    assert f"   {equation}: from the" in text
    assert f"{a.name} \u2192 {b.name}" in text and "Rotation" in text


def test_view3d_panels(scene, panels):
    context = _context(None, space="VIEW_3D")
    assert "Mark and solve" in _draw(panels.KANATANI_PT_view3d, context).text()
    image = load_sample("board")
    layout = _draw(panels.KANATANI_PT_view3d, context)
    assert image.name in layout.text() and "Focal length" in layout.text()
    targets = [e[3] for e in layout.log if e[:3] == ("opprop", "kanatani.apply_camera", "target")]
    assert targets == ["SCENE", "NEW"]
    assert "kanatani.fuse_focal" in _draw(panels.KANATANI_PT_view3d_images, context).operators()


# --- snapping -----------------------------------------------------------------------------------------------


def _props(layout, owner):
    return [entry[2] for entry in layout.log if entry[0] == "prop" and entry[1] == owner]


def _opprops(layout, idname):
    return {entry[2]: entry[3] for entry in layout.log if entry[0] == "opprop" and entry[1] == idname}


def test_the_snap_panel_snaps_the_active_line_or_all_with_the_images_settings(scene, panels):
    image = load_sample("board_lines")
    settings = image.kanatani
    settings.active_set_index = 1
    settings.line_sets[1].active_line_index = 2
    before = marks_snapshot(image)
    layout = _shown(panels, _context(image))["KANATANI_PT_snap"]
    assert marks_snapshot(image) == before  # draw() never writes
    assert layout.operators() == ["kanatani.snap_line", "kanatani.snap_all", "kanatani.detect_board"]
    assert ("operator", "kanatani.snap_line", "Snap Line") in layout.log
    assert _opprops(layout, "kanatani.snap_line") == {
        "image_name": image.name,
        "set_index": -1,
        "line_index": -1,
    }
    assert _opprops(layout, "kanatani.snap_all") == {"image_name": image.name}
    assert ("set", "enabled", False) not in layout.log
    assert _props(layout, "KANATANI_PG_snap_settings") == [
        "band_px",
        "angle_tolerance",
        "kind",
        "show_edge_points",
    ]
    assert _props(layout, "KANATANI_AP_preferences") == ["snap_on_release"]  # a preference, not per image
    set_name = settings.line_sets[1].name
    assert f"Line 3 of '{set_name}'\n   Not snapped" in layout.text()


def test_the_snap_panel_shows_what_the_snap_measured_until_the_line_moves(scene, panels):
    image = load_sample("board_lines")
    settings = image.kanatani
    settings.active_set_index = 0
    settings.line_sets[0].active_line_index = 1
    assert bpy.ops.kanatani.snap_line(image_name=image.name) == {"FINISHED"}
    line = settings.line_sets[0].lines[1]
    snap = line.edge_snap
    assert snap.is_snapped and snap.point_count > 100 and snap.kind == "valley"
    text = _draw(panels.KANATANI_PT_snap, _context(image)).text()
    name = settings.line_sets[0].name
    assert (
        f"Line 2 of '{name}'\n   Snapped to a dark line\n"
        f"   Moved {snap.move_max_px:.1f} px, turned {snap.turn_deg:.1f}\u00b0\n"
        f"   Residual RMS  {snap.rms_px:.3f} px\n"
        f"   Edge noise \u03b5  {snap.eps_px:.3f} px\n"
        f"   Edge points  {snap.point_count}"
    ) in text
    bpy.ops.kanatani.move_endpoint(
        image_name=image.name, set_index=0, line_index=1, endpoint=0, co=(line.p1[0] + 2.0, line.p1[1])
    )
    text = _draw(panels.KANATANI_PT_snap, _context(image)).text()
    assert f"Line 2 of '{name}'\n   Moved since it was snapped:\n   snap it again" in text
    assert "Residual RMS" not in text


def test_imported_edge_points_are_not_called_a_snap(scene, panels):
    image = load_sample("opencv_left11")
    settings = image.kanatani
    settings.active_set_index = 0
    settings.line_sets[0].active_line_index = 0
    text = _draw(panels.KANATANI_PT_snap, _context(image)).text()
    name = settings.line_sets[0].name
    assert f"Line 1 of '{name}'\n   9 edge points from its marks,\n   not snapped here" in text


def test_snap_buttons_are_greyed_out_until_there_is_something_to_snap(scene, panels):
    image = bpy.data.images.new("empty", 320, 240)
    layout = _draw(panels.KANATANI_PT_snap, _context(image))
    assert [e for e in layout.log if e[:2] == ("set", "enabled")] == [("set", "enabled", False)] * 2
    assert "Not snapped" not in layout.text()  # no active line to speak of
    image.kanatani.mode = "GRID"
    bpy.ops.kanatani.set_grid_point(image_name=image.name, index=0, co=(40.0, 40.0))
    layout = _draw(panels.KANATANI_PT_snap, _context(image))
    assert "kanatani.snap_line" not in layout.operators()  # lines only
    assert ("operator", "kanatani.snap_all", "Refine the Nine Points") in layout.log
    assert ("set", "enabled", False) in layout.log
    board = load_sample("board")
    layout = _draw(panels.KANATANI_PT_snap, _context(board))
    assert ("set", "enabled", False) not in layout.log
    # no pixels: the main panel says so and the Snap panel stays away
    missing = bpy.data.images.new("missing", 4, 4)
    missing.source = "FILE"
    missing.filepath = "//nothing.png"
    missing.reload()
    assert not panels.KANATANI_PT_snap.poll(_context(missing))


def test_detect_board_gets_the_pattern_and_the_inner_corners(scene, panels):
    image = load_sample("board")
    detect = bpy.context.window_manager.kanatani_detect
    layout = _draw(panels.KANATANI_PT_snap, _context(image))
    assert _props(layout, "KANATANI_PG_detect_settings") == ["pattern", "pattern_size", "target"]
    assert _opprops(layout, "kanatani.detect_board") == {
        "image_name": image.name,
        "pattern": "AUTO",
        "pattern_size": (0, 0),
        "target": "AUTO",
    }
    detect.pattern = "CHESSBOARD"
    detect.pattern_size = (9, 6)
    layout = _draw(panels.KANATANI_PT_snap, _context(image))
    assert _props(layout, "KANATANI_PG_detect_settings") == ["pattern", "pattern_size"]  # always lines
    assert _opprops(layout, "kanatani.detect_board") == {
        "image_name": image.name,
        "pattern": "CHESSBOARD",
        "pattern_size": (9, 6),
        "target": "AUTO",
    }
    detect.pattern = "GRID"
    detect.target = "LINES"
    layout = _draw(panels.KANATANI_PT_snap, _context(image))
    assert _props(layout, "KANATANI_PG_detect_settings") == ["pattern", "target"]  # no corners to count
    assert _opprops(layout, "kanatani.detect_board")["target"] == "LINES"
    # the panel's settings are the operator's: the same items and defaults
    rna = bpy.ops.kanatani.detect_board.get_rna_type().properties
    ours = type(detect).bl_rna.properties
    for name in ("pattern", "target"):
        assert ours[name].enum_items.keys() == rna[name].enum_items.keys()
        assert ours[name].default == rna[name].default
    assert tuple(ours["pattern_size"].default_array) == tuple(rna["pattern_size"].default_array)
    detect.pattern, detect.pattern_size, detect.target = "AUTO", (0, 0), "AUTO"
