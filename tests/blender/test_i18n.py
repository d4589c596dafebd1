# SPDX-License-Identifier: GPL-3.0-or-later
"""The add-on's composed text goes through Blender's translation functions (blender/i18n.py): panel labels
built at draw time, reports and poll() messages; the templates are translated before the numbers go in."""

from types import SimpleNamespace

import bpy
import pytest
from blender_test_support import MODULE, installed, load_sample
from test_panels import Layout


class Marking:
    """A stand-in for bpy.app.translations that marks every string it translates, by kind."""

    def __init__(self):
        self.calls = []

    def _mark(self, kind):
        def translate(msgid, context=None):
            self.calls.append((kind, msgid, context))
            return f"\u00ab{msgid}\u00bb"

        return translate

    def __getattr__(self, name):
        kinds = {"pgettext_iface": "iface", "pgettext_tip": "tip", "pgettext_rpt": "rpt"}
        if name not in kinds:
            raise AttributeError(name)
        return self._mark(kinds[name])


@pytest.fixture
def marking(extension, monkeypatch):
    fake = Marking()
    monkeypatch.setattr(installed("kanatani_addon.blender.i18n"), "_translations", fake)
    return fake


def test_the_result_panel_translates_its_templates(scene, marking):
    panels = installed("kanatani_addon.blender.panels")
    image = load_sample("board")
    result = installed("kanatani_addon.blender.problem").result_from_image(image)
    layout = Layout()
    panels.draw_result(layout, scene, image, result)
    labels = layout.labels()
    f = float(result["focal_px"])
    assert f"\u00abFocal length  {f:.1f} px\u00bb" in labels
    assert ("iface", "Focal length  {:.1f} px", None) in marking.calls
    assert ("iface", "Field of view  {:.1f}\u00b0 \u00d7 {:.1f}\u00b0", None) in marking.calls
    # every composed label came through iface_ (the static ones Blender translates by itself)
    composed = [text for text in labels if any(ch.isdigit() for ch in text)]
    assert composed and all(text.startswith("\u00ab") for text in composed), composed


def test_reports_translate_the_template_before_the_numbers(scene, marking):
    image = load_sample("board")
    reports = []
    operator = SimpleNamespace(report=lambda level, text: reports.append((level, text)))
    assert bpy.types.KANATANI_OT_solve.run(operator, bpy.context, image) == {"FINISHED"}
    ((level, text),) = [r for r in reports if r[0] == {"INFO"}]
    assert text.startswith("\u00abFocal length ") and "px (95%:" in text
    assert ("rpt", "Focal length {:.1f} px (95%: {:.1f} to {:.1f} px)", None) in marking.calls


def test_error_sentences_are_reported_through_rpt(scene, marking):
    with pytest.raises(RuntimeError) as info:
        bpy.ops.kanatani.solve(image_name="no such image")
    assert "\u00abThere is no image named 'no such image' in this file.\u00bb" in str(info.value)
    assert marking.calls[-1][0] == "rpt"


def test_poll_messages_are_tooltips(scene, marking):
    operators = installed("kanatani_addon.blender.operators")
    window = bpy.context.window
    if window is None:
        pytest.skip("this Blender has no window to hold an Image Editor")
    area = window.screen.areas[0]
    area.type = "IMAGE_EDITOR"
    with bpy.context.temp_override(window=window, area=area):
        assert operators.KANATANI_OT_solve.unavailable(bpy.context) == (
            "\u00abOpen the photo in the Image Editor first (Image > Open).\u00bb"
        )
    assert marking.calls[-1][0] == "tip"


def test_a_registered_translation_reaches_the_panel(scene):
    """With a real locale: the add-on's dictionary (registered under its module name) translates a label."""
    translations = bpy.app.translations
    if "fr_FR" not in translations.locales:
        pytest.skip("this Blender was built without translations")
    i18n = installed("kanatani_addon.blender.i18n")
    assert isinstance(i18n.TRANSLATIONS, dict)
    view = bpy.context.preferences.view
    before = (view.language, view.use_translate_interface)
    translations.unregister(MODULE)
    translations.register(MODULE, {"fr_FR": {("*", "Focal length  {:.1f} px"): "Focale  {:.1f} px"}})
    try:
        view.language = "fr_FR"
        view.use_translate_interface = True
        if translations.locale != "fr_FR":
            pytest.skip("the French locale could not be activated")
        layout = Layout()
        installed("kanatani_addon.blender.panels")._label(layout, "Focal length  {:.1f} px", 1234.5)
        assert layout.labels() == ["Focale  1234.5 px"]
    finally:
        view.language, view.use_translate_interface = before
        translations.unregister(MODULE)
        translations.register(MODULE, i18n.TRANSLATIONS)
