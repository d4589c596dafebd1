# SPDX-License-Identifier: GPL-3.0-or-later
"""Blender's conventions: property subtypes and units, enum item descriptions, the overlay export through
ExportHelper, new objects in the active collection, and the angle tolerance migrated from old files."""

import math

import bpy
import pytest
from blender_test_support import installed, load_sample

SUBTYPES = {
    ("KANATANI_PG_image", "square_size"): ("DISTANCE", "LENGTH"),
    ("KANATANI_PG_image", "reference_distance"): ("DISTANCE", "LENGTH"),
    ("KANATANI_PG_image", "line_noise_px"): ("PIXEL", "NONE"),
    ("KANATANI_PG_image", "focal_px"): ("PIXEL", "NONE"),
    ("KANATANI_PG_snap_settings", "band_px"): ("PIXEL", "NONE"),
    ("KANATANI_PG_snap_settings", "angle_tolerance"): ("ANGLE", "ROTATION"),
    ("KANATANI_PG_line_snap", "rms_px"): ("PIXEL", "NONE"),
    ("KANATANI_PG_line_snap", "eps_px"): ("PIXEL", "NONE"),
    ("KANATANI_PG_line_snap", "length_px"): ("PIXEL", "NONE"),
    ("KANATANI_PG_line_snap", "width_px"): ("PIXEL", "NONE"),
}


def _registered_classes():
    """Every class the extension registers, by name (property groups are not all in bpy.types)."""
    blender = installed("kanatani_addon.blender")
    found = {}
    for module in blender._registered:
        for cls in getattr(module, "classes", ()):
            found[cls.__name__] = cls
    for name in dir(bpy.types):
        if name.startswith("KANATANI_OT_"):
            found[name] = getattr(bpy.types, name)
    return found


@pytest.mark.parametrize(("owner", "name"), sorted(SUBTYPES))
def test_subtypes_and_units_are_declared(extension, owner, name):
    prop = _registered_classes()[owner].bl_rna.properties[name]
    assert (prop.subtype, prop.unit) == SUBTYPES[(owner, name)]


def _kanatani_structs():
    """(name, RNA struct, the base's property names) of every class with properties of its own."""
    for name, cls in sorted(_registered_classes().items()):
        if name.startswith("KANATANI_OT_"):
            module, op = cls.bl_idname.split(".")
            yield name, getattr(getattr(bpy.ops, module), op).get_rna_type(), set()
        elif name.startswith("KANATANI_PG_"):
            yield name, cls.bl_rna, set(bpy.types.PropertyGroup.bl_rna.properties.keys())
        elif name.startswith("KANATANI_AP_"):
            yield name, cls.bl_rna, set(bpy.types.AddonPreferences.bl_rna.properties.keys())


def test_every_enum_and_every_enum_item_is_described(extension):
    seen = 0
    for struct, rna, inherited in _kanatani_structs():
        for prop in rna.properties:
            if prop.type != "ENUM" or prop.identifier in inherited:
                continue
            seen += 1
            assert prop.description, f"{struct}.{prop.identifier}"
            for item in prop.enum_items:
                assert item.description and item.description != item.name, (struct, prop.identifier, item)
    assert seen >= 12


def test_the_overlay_export_is_an_export_helper(extension):
    from bpy_extras.io_utils import ExportHelper

    cls = bpy.types.KANATANI_OT_export_overlay_image
    assert issubclass(cls, ExportHelper)
    assert cls.filename_ext == ".png"
    props = bpy.ops.kanatani.export_overlay_image.get_rna_type().properties
    assert props["check_existing"].default is True  # the file browser warns before overwriting
    assert props["filter_glob"].default == "*.png" and props["filter_glob"].is_hidden
    assert props["filepath"].subtype == "FILE_PATH"

    class Typed:  # what the file browser holds while the user types a name
        filename_ext = cls.filename_ext
        check_extension = cls.check_extension
        filepath = "/tmp/out/board_overlay.jpg"

    op = Typed()
    assert cls.check(op, bpy.context) is True
    assert op.filepath == "/tmp/out/board_overlay.png"
    assert cls.check(op, bpy.context) is False  # already right: nothing changes


def _new_collection(scene, name):
    collection = bpy.data.collections.new(name)
    scene.collection.children.link(collection)
    layer = bpy.context.view_layer.layer_collection.children[collection.name]
    bpy.context.view_layer.active_layer_collection = layer
    assert bpy.context.collection == collection
    return collection


def test_new_cameras_and_boards_go_to_the_active_collection(scene):
    image = load_sample("board")
    shots = _new_collection(scene, "Shots")
    cube = bpy.data.objects["Cube"]
    cube.select_set(True)
    bpy.context.view_layer.objects.active = cube
    assert bpy.ops.kanatani.apply_camera(image_name=image.name, target="NEW", add_board=True) == {"FINISHED"}
    camera = bpy.data.objects[f"{image.name} Camera"]
    board = bpy.data.objects[f"{image.name} Board"]
    for obj in (camera, board):
        assert list(obj.users_collection) == [shots], obj.name
    # as Add > Object does: the new object is the only selected one and the active one
    assert not cube.select_get()
    assert board.select_get() and bpy.context.view_layer.objects.active == board
    # applying again updates them where they are
    other = _new_collection(scene, "Other")
    assert bpy.ops.kanatani.apply_camera(image_name=image.name, target="NEW", add_board=True) == {"FINISHED"}
    assert list(camera.users_collection) == [shots]
    assert list(board.users_collection) == [shots]
    assert len(other.objects) == 0


def test_a_linked_active_collection_falls_back_to_the_scene_collection(scene):
    camera = installed("kanatani_addon.blender.camera")
    collection = _new_collection(scene, "Shots")
    assert camera.target_collection(scene, bpy.context) == collection
    assert camera.target_collection(scene, None) == scene.collection
    other_scene = bpy.data.scenes.new("Other")
    assert camera.target_collection(other_scene, bpy.context) == other_scene.collection


def test_the_scripting_api_without_a_context_uses_the_scene_collection(scene):
    camera = installed("kanatani_addon.blender.camera")
    image = load_sample("board")
    _new_collection(scene, "Shots")
    result = installed("kanatani_addon.blender.problem").result_from_image(image)
    obj = camera.apply_result(scene, image, result, target="NEW")
    assert list(obj.users_collection) == [scene.collection]


def test_the_angle_tolerance_is_an_angle_the_snap_reads_in_degrees(scene):
    snap_ops = installed("kanatani_addon.blender.snap_ops")
    image = bpy.data.images.new("photo", 16, 16)
    snap = image.kanatani_snap
    assert snap.angle_tolerance == pytest.approx(math.radians(2.5), rel=1e-7)
    assert snap_ops.angle_tolerance_deg(snap) == 2.5  # exactly the degrees of the default
    snap.angle_tolerance = math.radians(7.25)
    assert snap_ops._options(image)["angle_tol_deg"] == 7.25
    snap.angle_tolerance = math.radians(45.0)
    assert snap_ops.angle_tolerance_deg(snap) == 20.0  # the property's maximum, as before


def test_files_saved_with_degrees_are_migrated_on_load(scene, tmp_path):
    """Before the ANGLE subtype the tolerance was stored in degrees as 'angle_tol_deg'; such a file keeps
    that value as a plain ID property, which loading converts."""
    old = bpy.data.images.new("old", 16, 16)
    old.use_fake_user = True
    old.kanatani_snap["angle_tol_deg"] = 6.0
    untouched = bpy.data.images.new("untouched", 16, 16)
    untouched.use_fake_user = True
    untouched.kanatani_snap.angle_tolerance = math.radians(4.0)
    broken = bpy.data.images.new("broken", 16, 16)
    broken.use_fake_user = True
    broken.kanatani_snap["angle_tol_deg"] = "six"
    path = str(tmp_path / "old.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    old = bpy.data.images["old"].kanatani_snap
    assert old.angle_tolerance == pytest.approx(math.radians(6.0), rel=1e-7)
    assert "angle_tol_deg" not in old.keys()
    assert bpy.data.images["untouched"].kanatani_snap.angle_tolerance == pytest.approx(math.radians(4.0))
    assert bpy.data.images["broken"].kanatani_snap.angle_tolerance == pytest.approx(math.radians(2.5))
    # saved again and loaded again: the new value stays
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    assert bpy.data.images["old"].kanatani_snap.angle_tolerance == pytest.approx(math.radians(6.0), rel=1e-7)
