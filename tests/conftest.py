# SPDX-License-Identifier: GPL-3.0-or-later
"""Session-wide setup shared by every test directory.

Blender reads BLENDER_USER_RESOURCES once, when bpy is first imported. Any test module may import bpy
(the sample renderer does), so the isolated user directory is chosen here, before anything else, and the
extension tests in tests/blender/ reuse it. Inside a real Blender binary the runner has already set it.
"""

import os
import sys
import tempfile

if "bpy" not in sys.modules and not os.environ.get("KANATANI_TEST_USER_DIR"):
    os.environ["KANATANI_TEST_USER_DIR"] = tempfile.mkdtemp(prefix="kanatani_test_user_")
    os.environ["BLENDER_USER_RESOURCES"] = os.environ["KANATANI_TEST_USER_DIR"]

# Test helpers are imported by their bare names (``from nvector_synth import ...``); with pytest's importlib
# import mode (which lets tests/nvector and tests/blender both have a test_cli.py) nothing else puts their
# folders on sys.path.
_TESTS = os.path.dirname(os.path.abspath(__file__))
for _sub in ("nvector", "blender", "ui"):
    _path = os.path.join(_TESTS, _sub)
    if _path not in sys.path:
        sys.path.insert(0, _path)
