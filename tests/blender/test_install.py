# SPDX-License-Identifier: GPL-3.0-or-later
"""The built zip installs into the isolated user directory, registers everything, and disables cleanly."""

import os

import bpy
from blender_test_support import MODULE, ensure_enabled, load_sample

OPERATORS = (
    "add_line",
    "move_endpoint",
    "remove_line",
    "add_line_set",
    "remove_line_set",
    "set_grid_point",
    "set_reference_point",
    "clear_marks",
    "solve",
    "apply_camera",
    "import_marks",
    "export_marks",
    "load_sample",
    "fuse_focal",
    "relative_motion",
)
PANELS = (
    "KANATANI_PT_image",
    "KANATANI_PT_line_sets",
    "KANATANI_PT_grid",
    "KANATANI_PT_result",
    "KANATANI_PT_camera",
    "KANATANI_PT_io",
    "KANATANI_PT_images",
    "KANATANI_PT_view3d",
    "KANATANI_PT_snap",
)


def _operator_exists(name):
    try:
        getattr(bpy.ops.kanatani, name).get_rna_type()
    except KeyError:
        return False
    return True


def _our_registered_classes():
    """Every registered bpy class whose Python module belongs to the installed extension."""
    found = set()
    for base in (
        bpy.types.Operator,
        bpy.types.Panel,
        bpy.types.Menu,
        bpy.types.UIList,
        bpy.types.PropertyGroup,
        bpy.types.WorkSpaceTool,
        bpy.types.Macro,
        bpy.types.AddonPreferences,
    ):
        stack = list(base.__subclasses__())
        while stack:
            cls = stack.pop()
            stack.extend(cls.__subclasses__())
            if cls.__module__.startswith(MODULE) and getattr(cls, "is_registered", False):
                found.add(cls.__name__)
    found.update(name for name in dir(bpy.types) if name.startswith(("KANATANI_", "kanatani")))
    return found


def test_user_directory_is_isolated(user_dir, extension):
    assert os.path.realpath(bpy.utils.resource_path("USER")) == user_dir
    installed_at = os.path.realpath(os.path.dirname(extension.__file__))
    assert installed_at == os.path.join(user_dir, "extensions", "user_default", "kanatani_calibration")
    assert os.path.isfile(os.path.join(installed_at, "blender_manifest.toml"))
    assert os.path.isdir(os.path.join(installed_at, "samples", "board"))
    # dev files stay out of the zip
    assert not os.path.exists(os.path.join(installed_at, "tests"))
    assert not os.path.exists(os.path.join(installed_at, "scripts"))
    # the Apache-2.0 photos stay in the repository (tests, benchmarks): the platform takes CC0 assets only
    assert not os.path.exists(os.path.join(installed_at, "samples", "opencv_chessboard"))
    assert sorted(os.listdir(os.path.join(installed_at, "samples"))) == [
        "README.md",
        "board",
        "board_lens",
        "board_portrait",
        "index.json",
    ]


def test_everything_is_registered(scene):
    for name in OPERATORS:
        assert _operator_exists(name), name
        rna = getattr(bpy.ops.kanatani, name).get_rna_type()
        assert "image_name" in rna.properties, name
    for name in PANELS:
        assert hasattr(bpy.types, name), name
        assert getattr(bpy.types, name).bl_category == "Calibrate"
    assert isinstance(bpy.types.Image.bl_rna.properties["kanatani"], bpy.types.PointerProperty)
    assert bpy.types.KANATANI_PT_image.bl_space_type == "IMAGE_EDITOR"
    assert bpy.types.KANATANI_PT_view3d.bl_space_type == "VIEW_3D"


def test_data_changing_operators_are_undo_steps(scene):
    for name in OPERATORS:
        cls = getattr(bpy.types, f"KANATANI_OT_{name}")
        if name == "export_marks":  # writes a file, changes no data
            assert "UNDO" not in cls.bl_options
        else:
            assert {"REGISTER", "UNDO"} <= cls.bl_options, name


def test_disable_and_enable_leave_no_classes_and_no_errors(scene, capfd):
    image = load_sample("board")
    name = image.name
    before = _our_registered_classes()
    assert {
        "KANATANI_PT_image",
        "KANATANI_OT_solve",
        "KANATANI_PG_image",
        "KANATANI_PT_snap",
        "KANATANI_AP_preferences",
    } <= before

    capfd.readouterr()
    bpy.ops.preferences.addon_disable(module=MODULE)
    out, err = capfd.readouterr()
    assert "Traceback" not in out + err and "Error" not in out + err, out + err
    assert MODULE not in bpy.context.preferences.addons
    assert _our_registered_classes() == set()
    assert not hasattr(bpy.types.Image, "kanatani")
    assert not hasattr(bpy.types.WindowManager, "kanatani_fused_json")
    for op in OPERATORS:
        assert not _operator_exists(op), op

    bpy.ops.preferences.addon_enable(module=MODULE)
    out, err = capfd.readouterr()
    assert "Traceback" not in out + err and "already registered" not in out + err, out + err
    assert MODULE in bpy.context.preferences.addons
    assert _our_registered_classes() == before
    # the marks were stored on the image all along and come back with the properties
    image = bpy.data.images[name]
    assert image.kanatani.mode == "GRID"
    assert sum(p.is_set for p in image.kanatani.grid_points) == 9
    assert bpy.ops.kanatani.solve(image_name=name) == {"FINISHED"}

    # and once more, to be sure a second cycle is as clean as the first
    bpy.ops.preferences.addon_disable(module=MODULE)
    bpy.ops.preferences.addon_enable(module=MODULE)
    out, err = capfd.readouterr()
    assert "Traceback" not in out + err, out + err
    assert _our_registered_classes() == before
    ensure_enabled()
