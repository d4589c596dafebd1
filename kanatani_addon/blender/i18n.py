# SPDX-License-Identifier: GPL-3.0-or-later
"""The add-on's UI text through Blender's translation system (bpy.app.translations).

Blender translates operator and property names and descriptions, panel labels and static ``text=`` strings
by itself. Text the add-on composes needs explicit calls, on the template before the numbers go in, so that
a translation can move them:

- :func:`iface_` for interface text (panel labels built at draw time; pass ``translate=False`` to the
  layout call, since the text is translated already),
- :func:`tip_` for tooltips (poll() messages),
- :func:`rpt_` for reports (``self.report``), the style of Blender's own ``rpt_``.

The translations the add-on ships are :data:`TRANSLATIONS` (``{locale: {(context, msgid): text}}``), empty
for now: Blender's own dictionary already covers words like "Solve" or "Camera", and a translator adds a
locale here (Blender's "Manage UI translations" add-on can collect the strings).
"""

import bpy

from .preferences import ADDON_ID

# Looked up at every call rather than bound at import, so that tests can watch what goes through it.
_translations = bpy.app.translations

TRANSLATIONS = {}


def iface_(msgid, context=None):
    """``msgid`` translated for the interface (labels)."""
    return _translations.pgettext_iface(msgid, context)


def tip_(msgid, context=None):
    """``msgid`` translated as a tooltip."""
    return _translations.pgettext_tip(msgid, context)


def rpt_(msgid, context=None):
    """``msgid`` translated as a report (Blender 4.0+ has its own category; before, tooltips)."""
    translate = getattr(_translations, "pgettext_rpt", None) or _translations.pgettext_tip
    return translate(msgid, context)


def register():
    bpy.app.translations.register(ADDON_ID or __package__, TRANSLATIONS)


def unregister():
    bpy.app.translations.unregister(ADDON_ID or __package__)
