# SPDX-License-Identifier: GPL-3.0-or-later
"""Import fSpy Project: an fSpy project (.fspy) becomes a packed image with its control points as marks.

The file is read and converted by ``kanatani_addon.io.fspy`` (no Blender there); this module loads the
embedded photo into Blender, packs it into the .blend (the project file may move), and stores the marks the
way Import Marks does (``parse_problem_marks`` then ``write_marks``), then solves once. Everything is one
undo step; a file that cannot be used changes nothing (a half-made image is removed again).

Menus: Image Editor > Image > Import fSpy Project, File > Import > fSpy Project (Kanatani Calibration), and
a button in the "From fSpy" sub-panel of the Calibrate tab.
"""

import os
import tempfile

import bpy
from bpy.props import StringProperty
from bpy_extras.io_utils import ImportHelper

from ..io.fspy import problem_from_fspy, read_fspy_file
from ..nvector.errors import CalibrationError
from .i18n import rpt_
from .operators import KanataniOperator, _show_in_editor
from .problem import image_size, parse_problem_marks, write_marks
from .properties import keep_image
from .solving import solve_image


def load_embedded_image(project, path):
    """A new Blender image of the project's photo, packed into the .blend; raises CalibrationError when
    Blender cannot read it. The photo goes through a temporary file, since Blender loads images from files;
    the packed copy keeps the name and a relative path ``//<project name><ext>`` (where Unpack puts it)."""
    stem = os.path.splitext(os.path.basename(path))[0] or "fspy"
    filename = stem + project.image_extension
    with tempfile.TemporaryDirectory(prefix="kanatani_fspy_") as tmp:
        tmp_path = os.path.join(tmp, filename)
        with open(tmp_path, "wb") as fh:
            fh.write(project.image_bytes)
        try:
            image = bpy.data.images.load(tmp_path, check_existing=False)
        except RuntimeError:
            image = None
        if image is not None and (image.size[0] == 0 or image.size[1] == 0):
            bpy.data.images.remove(image)
            image = None
        if image is None:
            kind = project.image_format.upper() if project.image_format else "an unknown format"
            raise CalibrationError(
                f"Blender cannot read the photo inside '{os.path.basename(path)}' ({kind}); open the project "
                "in fSpy, load the photo as PNG or JPEG and save it again."
            )
        image.pack()
    image.name = filename
    image.filepath_raw = "//" + filename
    return image


class KANATANI_OT_import_fspy(KanataniOperator, bpy.types.Operator, ImportHelper):
    """Load an fSpy project: its photo as a packed image and its control points as marks, ready for more
    lines"""

    bl_idname = "kanatani.import_fspy"
    bl_label = "Import fSpy Project"
    bl_options = {"REGISTER", "UNDO"}
    uses_image = False
    doing = "importing the fSpy project"

    filename_ext = ".fspy"
    filter_glob: StringProperty(default="*.fspy", options={"HIDDEN"})

    def run(self, context, image):
        if not self.filepath:
            raise CalibrationError("Give the path of an fSpy project (.fspy) to import.")
        path = bpy.path.abspath(self.filepath)
        name = os.path.basename(path)
        project = read_fspy_file(path)
        image = load_embedded_image(project, path)
        try:
            size = image_size(image)
            imported = problem_from_fspy(project.state, size, name)
            marks = parse_problem_marks(imported.problem, size)
        except Exception:
            bpy.data.images.remove(image)
            raise
        write_marks(image.kanatani, marks)
        keep_image(image)
        _show_in_editor(context, image)
        result, error = solve_image(image)
        notes = list(project.notes) + list(imported.notes)
        if project.image_size is not None and tuple(project.image_size) != tuple(size):
            notes.append(
                f"The photo's header says {project.image_size[0]} x {project.image_size[1]} pixels, Blender "
                f"decoded {size[0]} x {size[1]}; the marks follow Blender's image."
            )
        for note in notes:
            self.report({"INFO"}, rpt_(note))
        count = sum(len(lines) for lines in imported.problem["lines"].values())
        if result is not None:
            solved = rpt_("f = {:.1f} px").format(result["focal_px"])
        else:
            solved = rpt_("not solved yet")
        self.report(
            {"INFO"},
            rpt_("Imported '{}' as image '{}': {} line set(s), {} lines ({}).").format(
                name, image.name, len(imported.problem["lines"]), count, solved
            ),
        )
        return {"FINISHED"}


def _menu_entry(self, context):
    self.layout.operator(KANATANI_OT_import_fspy.bl_idname, text="Import fSpy Project...", icon="IMPORT")


def _file_import_entry(self, context):
    self.layout.operator(
        KANATANI_OT_import_fspy.bl_idname, text="fSpy Project (Kanatani Calibration) (.fspy)"
    )


class KANATANI_PT_fspy(bpy.types.Panel):
    """A sub-panel of the Calibrate tab's main panel (its own class, so panels.py stays as it is)."""

    bl_idname = "KANATANI_PT_fspy"
    bl_label = "From fSpy"
    bl_space_type = "IMAGE_EDITOR"
    bl_region_type = "UI"
    bl_category = "Calibrate"
    bl_parent_id = "KANATANI_PT_image"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        layout.operator(KANATANI_OT_import_fspy.bl_idname, text="Import fSpy Project", icon="IMPORT")
        layout.label(text="The photo and its lines become marks")


# (menu type name, draw function): each gets the entry appended on register
_ENTRIES = (
    ("IMAGE_MT_image", _menu_entry),
    ("TOPBAR_MT_file_import", _file_import_entry),
)


def register():
    bpy.utils.register_class(KANATANI_OT_import_fspy)
    bpy.utils.register_class(KANATANI_PT_fspy)
    for type_name, draw in _ENTRIES:
        owner = getattr(bpy.types, type_name, None)
        if owner is not None:
            owner.append(draw)


def unregister():
    for type_name, draw in _ENTRIES:
        owner = getattr(bpy.types, type_name, None)
        if owner is not None:
            owner.remove(draw)
    bpy.utils.unregister_class(KANATANI_PT_fspy)
    bpy.utils.unregister_class(KANATANI_OT_import_fspy)
