# SPDX-License-Identifier: GPL-3.0-or-later
"""poll() of every operator: in an Image Editor (where the buttons are) the button greys out with the reason
as tooltip when the operator cannot run, and is available when it can; outside an Image Editor (scripts,
which name the image with image_name) the add-on's operators let the call through to execute()."""

import contextlib
import os

import bpy
import pytest
from blender_test_support import SAMPLES

OPEN_PHOTO = "Open the photo in the Image Editor first (Image > Open)."


@pytest.fixture
def editor(scene):
    """An Image Editor area of the window (the first area of the default screen, converted)."""
    window = bpy.context.window
    if window is None or window.screen is None:
        pytest.skip("this Blender has no window to hold an Image Editor")
    area = window.screen.areas[0]
    area.type = "IMAGE_EDITOR"
    return window, area


@contextlib.contextmanager
def _in(editor):
    window, area = editor
    with bpy.context.temp_override(window=window, area=area):
        yield area.spaces.active


def poll_message(editor, image, name):
    """None when kanatani.<name> is available with ``image`` in the editor, else poll()'s tooltip."""
    with _in(editor) as space:
        space.image = image
        op = getattr(bpy.ops.kanatani, name)
        if op.poll():
            return None
        with pytest.raises(RuntimeError) as info:
            op()  # refused by poll(): nothing runs
    text = str(info.value).strip()
    prefix = f"Operator bpy.ops.kanatani.{name}.poll() "
    assert text.startswith(prefix), text
    return text[len(prefix) :]


def photo(name="photo", mode="LINES"):
    image = bpy.data.images.new(name, 64, 48)
    image.kanatani.mode = mode
    return image


def add_line(image, set_index=-1):
    assert bpy.ops.kanatani.add_line(image_name=image.name, set_index=set_index, p1=(2, 3), p2=(40, 9)) == {
        "FINISHED"
    }


IMAGE_OPERATORS = (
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
    "lens_from_movie_clip",
    "estimate_lens",
    "detect_lines",
    "import_marks",
    "export_marks",
    "snap_line",
    "snap_all",
    "detect_board",
    "export_overlay_image",
    "mark_tool",
    "mark_hover",
    "mark_delete",
    "mark_set_key",
    "mark_place_reference",
)
SCENE_OPERATORS = ("load_sample", "import_fspy", "fuse_focal", "relative_motion")


def test_every_operator_is_covered(extension):
    names = {name.removeprefix("KANATANI_OT_") for name in dir(bpy.types) if name.startswith("KANATANI_OT_")}
    assert names == set(IMAGE_OPERATORS) | set(SCENE_OPERATORS)
    for name in names:
        assert callable(getattr(getattr(bpy.types, "KANATANI_OT_" + name), "poll", None)), name


@pytest.mark.parametrize("name", IMAGE_OPERATORS)
def test_without_an_image_the_button_says_open_one(editor, name):
    assert poll_message(editor, None, name) == OPEN_PHOTO


def test_an_image_without_pixels_is_refused_where_pixels_are_needed(editor):
    image = bpy.data.images.new("missing", 8, 8)
    image.source = "FILE"
    image.filepath = "/nonexistent/kanatani_missing.png"
    image.reload()
    assert tuple(image.size) == (0, 0)
    message = "The image 'missing' has no pixels; check its file path, or reload it."
    for name in ("add_line", "solve", "import_marks", "detect_board", "export_overlay_image"):
        assert poll_message(editor, image, name) == message, name
    assert poll_message(editor, image, "mark_tool") == OPEN_PHOTO


def test_line_operators_follow_the_marks(editor):
    image = photo()
    for name in ("move_endpoint", "remove_line", "snap_line"):
        assert poll_message(editor, image, name).startswith("There is no line"), name
    assert poll_message(editor, image, "remove_line_set") == "There is no line set to remove."
    for name in ("solve", "export_marks"):
        assert poll_message(editor, image, name) is not None, name
    assert poll_message(editor, image, "clear_marks") == "There is nothing to clear: the image has no marks."
    assert poll_message(editor, image, "snap_all") == "There are no lines to snap; mark some lines first."
    assert poll_message(editor, image, "add_line") is None
    assert poll_message(editor, image, "add_line_set") is None

    assert bpy.ops.kanatani.add_line_set(image_name=image.name, axis="X") == {"FINISHED"}
    assert poll_message(editor, image, "remove_line_set") is None
    assert poll_message(editor, image, "snap_line") == "The set 'X lines' has no lines to snap."
    assert poll_message(editor, image, "remove_line") == "The set 'X lines' has no lines."
    add_line(image)
    for name in (
        "move_endpoint",
        "remove_line",
        "snap_line",
        "snap_all",
        "solve",
        "export_marks",
        "clear_marks",
    ):
        assert poll_message(editor, image, name) is None, name

    for axis in ("Y", "Z"):
        assert bpy.ops.kanatani.add_line_set(image_name=image.name, axis=axis) == {"FINISHED"}
    assert poll_message(editor, image, "add_line_set") == "All three axes X, Y and Z have a line set already."


def test_mode_decides_between_lines_grid_points_and_reference_points(editor):
    image = photo(mode="GRID")
    grid_only = "Grid points belong to Grid Board mode; switch the mode first."
    lines_only = "Reference points belong to Line Sets mode; switch the mode first."
    assert poll_message(editor, image, "set_grid_point") is None
    assert poll_message(editor, image, "add_line") == (
        "This image is in Grid Board mode; switch the mode to Line Sets to mark lines."
    )
    assert poll_message(editor, image, "set_reference_point") == lines_only
    assert poll_message(editor, image, "mark_place_reference") == lines_only
    assert poll_message(editor, image, "snap_line") == "In Grid Board mode, Snap All refines the grid points."
    assert poll_message(editor, image, "snap_all") == "Mark all nine grid points before snapping."
    assert poll_message(editor, image, "solve") == "Mark lines (or the grid points) first."
    assert bpy.ops.kanatani.set_grid_point(image_name=image.name, co=(5, 5)) == {"FINISHED"}
    assert poll_message(editor, image, "solve") is None
    assert poll_message(editor, image, "snap_all") == "Mark all nine grid points before snapping."

    image.kanatani.mode = "LINES"
    assert poll_message(editor, image, "set_grid_point") == grid_only
    for name in ("add_line", "set_reference_point", "mark_place_reference", "mark_tool", "detect_board"):
        assert poll_message(editor, image, name) is None, name


def test_apply_needs_marks_or_a_result_somewhere(editor):
    image = photo()
    assert poll_message(editor, image, "apply_camera") == "Mark and solve the image first."
    other = photo("other")
    other.kanatani.result_json = "{}"  # the list of calibrated images applies it through image_name
    assert poll_message(editor, image, "apply_camera") is None
    other.kanatani.result_json = ""
    add_line(image)
    assert poll_message(editor, image, "apply_camera") is None


def test_the_lens_estimate_needs_marks_and_detection_a_photo(editor):
    image = photo()
    assert poll_message(editor, image, "estimate_lens") == "Mark lines (or the grid points) first."
    assert poll_message(editor, image, "detect_lines") is None
    add_line(image)
    assert poll_message(editor, image, "estimate_lens") is None


def test_lens_from_movie_clip_needs_a_clip(editor):
    image = photo()
    assert poll_message(editor, image, "lens_from_movie_clip") == (
        "There is no Movie Clip in this file; open the tracked clip first."
    )
    bpy.data.movieclips.load(os.path.join(SAMPLES, "board", "board.png"))
    assert poll_message(editor, image, "lens_from_movie_clip") is None


@pytest.mark.parametrize(
    ("name", "needed", "message"),
    [
        ("fuse_focal", 2, "Fusing needs at least two solved images of one camera with 'Use in Fusion' on."),
        ("relative_motion", 2, "The relative motion needs two solved images."),
    ],
)
def test_several_image_operators_need_two_solved_images(editor, name, needed, message):
    images = [photo(f"photo{i}") for i in range(needed)]
    assert poll_message(editor, None, name) == message
    images[0].kanatani.result_json = "{}"
    assert poll_message(editor, images[0], name) == message
    images[1].kanatani.result_json = "{}"
    assert poll_message(editor, None, name) is None
    if name == "fuse_focal":
        images[1].kanatani.include_in_fusion = False
        assert poll_message(editor, None, name) == message
        images[1].kanatani.include_in_fusion = True
        images[1].kanatani.use_known_focal = True  # a given focal length is not a measurement to fuse
        assert poll_message(editor, None, name) == message


def test_samples_and_fspy_projects_can_always_be_loaded(editor):
    assert poll_message(editor, None, "load_sample") is None
    assert poll_message(editor, None, "import_fspy") is None


def test_outside_an_image_editor_scripts_name_the_image(scene):
    """No Image Editor in the context: poll() lets the add-on's operators through (image_name is theirs)."""
    assert bpy.context.space_data is None
    for name in IMAGE_OPERATORS + SCENE_OPERATORS:
        if name.startswith("mark_"):
            continue  # the marking tool's operators only work in the Image Editor
        assert getattr(bpy.ops.kanatani, name).poll(), name
    for name in ("mark_tool", "mark_hover", "mark_delete", "mark_set_key", "mark_place_reference"):
        assert not getattr(bpy.ops.kanatani, name).poll(), name
    # and execute() still refuses with a sentence
    with pytest.raises(RuntimeError, match="No image: open the photo in the Image Editor first"):
        bpy.ops.kanatani.solve()
