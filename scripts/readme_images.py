# SPDX-License-Identifier: GPL-3.0-or-later
"""Copy the demo's annotated pictures into docs/images/ for the README, scaled down to stay small.

python scripts/readme_images.py [--out out]      (run `make demo` first)
"""

import argparse
import os
import sys

from PIL import Image

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PICTURES = {
    "board_overlay.png": "demo_overlay.png",
    "opencv_left11_overlay.png": "demo_overlay_photo.png",
    "board_lens_overlay.png": "demo_overlay_lens.png",
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join(ROOT, "out"))
    ap.add_argument("--width", type=int, default=960)
    args = ap.parse_args()
    dest = os.path.join(ROOT, "docs", "images")
    os.makedirs(dest, exist_ok=True)
    for src_name, dst_name in PICTURES.items():
        src = os.path.join(args.out, src_name)
        if not os.path.isfile(src):
            print(f"error: {src} does not exist; run `make demo` first.", file=sys.stderr)
            return 2
        img = Image.open(src).convert("RGB")
        if img.width > args.width:
            img = img.resize((args.width, round(img.height * args.width / img.width)), Image.LANCZOS)
        img.save(os.path.join(dest, dst_name), optimize=True)
        print(f"wrote docs/images/{dst_name} ({img.width}x{img.height})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
