# SPDX-License-Identifier: GPL-3.0-or-later
"""Build and validate the extension zip with Blender's own builder (blender_ext.py from the bpy wheel).

Usage: python scripts/build_extension.py [--output-dir dist] [--validate-only]

The builder and the list of valid tags are located inside the installed bpy wheel, without importing bpy
(which would take seconds). The zip is rebuilt only when a file that goes into it changed.
"""

from __future__ import annotations

import argparse
import fcntl
import glob
import hashlib
import os
import subprocess
import sys
import tomllib

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _site_packages() -> list[str]:
    import site

    paths = list(site.getsitepackages())
    paths.append(site.getusersitepackages())
    return [p for p in paths if os.path.isdir(p)]


def find_blender_tools() -> tuple[str, str]:
    """Return (blender_ext.py, tags.py) from the installed bpy wheel."""
    for sp in _site_packages():
        ext = sorted(
            glob.glob(
                os.path.join(sp, "bpy", "*", "scripts", "addons_core", "bl_pkg", "cli", "blender_ext.py")
            )
        )
        tags = sorted(
            glob.glob(
                os.path.join(sp, "bpy", "*", "scripts", "modules", "_bpy_internal", "extensions", "tags.py")
            )
        )
        if ext and tags:
            return ext[-1], tags[-1]
    sys.exit("error: Blender's extension builder was not found; run `make setup` to install bpy into .venv.")


def source_digest() -> str:
    """A digest of every file that can end up in the zip (the build excludes dev paths itself)."""
    h = hashlib.sha256()
    parts = ["blender_manifest.toml", "__init__.py", "LICENSE", "README.md"]
    for base in ("kanatani_addon", "samples"):
        for dirpath, dirnames, filenames in os.walk(os.path.join(ROOT, base)):
            dirnames[:] = sorted(d for d in dirnames if d != "__pycache__")
            for name in sorted(filenames):
                parts.append(os.path.relpath(os.path.join(dirpath, name), ROOT))
    for rel in parts:
        path = os.path.join(ROOT, rel)
        if os.path.isfile(path):
            h.update(rel.encode())
            with open(path, "rb") as fh:
                h.update(hashlib.sha256(fh.read()).digest())
    return h.hexdigest()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output-dir", default="dist")
    ap.add_argument("--validate-only", action="store_true")
    args = ap.parse_args()

    blender_ext, tags = find_blender_tools()
    with open(os.path.join(ROOT, "blender_manifest.toml"), "rb") as fh:
        manifest = tomllib.load(fh)
    out_dir = os.path.join(ROOT, args.output_dir)
    zip_path = os.path.join(out_dir, f"{manifest['id']}-{manifest['version']}.zip")
    stamp = zip_path + ".sha256"

    os.makedirs(out_dir, exist_ok=True)
    # Tests, the demo and developers may build at the same time: serialise, and replace the zip atomically
    # so that nobody ever sees a half-written one.
    with open(os.path.join(out_dir, ".build.lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not args.validate_only:
            digest = source_digest()
            if os.path.isfile(zip_path) and os.path.isfile(stamp) and open(stamp).read().strip() == digest:
                print(f"extension zip up to date: {os.path.relpath(zip_path, ROOT)}")
            else:
                tmp_zip = zip_path + f".{os.getpid()}.tmp.zip"
                res = subprocess.run(
                    [
                        sys.executable,
                        blender_ext,
                        "build",
                        "--source-dir",
                        ROOT,
                        "--output-filepath",
                        tmp_zip,
                        "--valid-tags",
                        tags,
                    ],
                    capture_output=True,
                    text=True,
                )
                if res.returncode != 0:
                    sys.stderr.write(res.stdout + res.stderr)
                    print("error: Blender's builder refused the extension (see above).", file=sys.stderr)
                    return 1
                os.replace(tmp_zip, zip_path)
                with open(stamp, "w") as fh:
                    fh.write(digest + "\n")
                print(f"built {os.path.relpath(zip_path, ROOT)}")
        res = subprocess.run(
            [sys.executable, blender_ext, "validate", zip_path, "--valid-tags", tags],
            capture_output=True,
            text=True,
        )
        if res.returncode != 0:
            sys.stderr.write(res.stdout + res.stderr)
            print("error: the extension zip did not pass Blender's validator (see above).", file=sys.stderr)
            return 1
        print("extension zip passes blender_ext.py validate (tags checked)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
