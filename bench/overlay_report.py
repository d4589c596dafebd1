# SPDX-License-Identifier: GPL-3.0-or-later
"""The overlay's draw time in the real Blender GUI, for bench/RESULTS.md (issue 11, item 5).

The numbers are not measured by bench/run.py (it runs without a screen): they come from
``scripts/gui_session.py --mode bench --bench-json bench/overlay_timing.json`` in the real Blender GUI
(bench/overlay_timing.md says how), committed with the date, the commit and the machine's load. This module
reads that JSON and writes the section and the target rows of the report.
"""

import json
import os

HERE = os.path.dirname(os.path.abspath(__file__))
TIMING_JSON = os.path.join(HERE, "overlay_timing.json")

# scene name in the JSON -> (label, target of the callback's Python time in ms)
SCENES = {
    "30 snapped lines, edge points, lens": ("30 snapped lines (3600 edge points shown), lens", 4.0),
    "300 lines": ("300 lines", 10.0),
}
ROWS = (
    ("moving", "pointer moving (cached frame, loupe)"),
    ("drag", "dragging a line's end (built at every frame)"),
    ("view", "panning and zooming (built at every frame)"),
    ("rebuilt", "built from nothing at every frame (all caches emptied: a new result)"),
)


def load(path=TIMING_JSON):
    """The committed GUI timings, or None when there are none."""
    if not os.path.isfile(path):
        return None
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def python_ms(entry, row, clock="cpu"):
    """(median, p90) ms of the callback's time outside the gpu draw calls, for one row of a scene: CPU
    time of Blender's main thread (clock "cpu") or wall time ("wall")."""
    name = "cpu_without_batch_draw" if clock == "cpu" else "without_batch_draw"
    stats = (entry.get(f"{row}_frames") or {}).get(name)
    if not stats:
        return None
    return stats["median_ms"], stats["p90_ms"]


def targets(data):
    """Rows (target, measured, verdict, note) for the report's targets table."""
    out = []
    if not data:
        return out
    for name, (label, limit) in SCENES.items():
        entry = data["scenes"].get(name)
        if not entry:
            continue
        cells = {row: python_ms(entry, row) for row, _ in ROWS[:3]}
        if any(v is None for v in cells.values()):
            continue
        worst = max(v[0] for v in cells.values())
        meas = ", ".join(f"{row} {v[0]:.1f} ms" for row, v in cells.items())
        walls = {row: python_ms(entry, row, "wall") for row, _ in ROWS[:3]}
        wall = ", ".join(f"{row} {v[0]:.1f} ms" for row, v in walls.items() if v is not None)
        out.append(
            (
                f"Overlay draw, {label}: <= {limit:g} ms of Python per frame (real GUI)",
                meas,
                _verdict(worst, max((v[0] for v in walls.values() if v is not None), default=None), limit),
                f"medians of the main thread's CPU time outside the gpu draw calls, measured in the real "
                f"Blender GUI on {data['meta']['date']} (commit {data['meta']['commit']}); wall time on the "
                f"shared machine (load {data['meta'].get('load_average', [0])[0]:.1f} on 2 cores): {wall}; "
                "bench/overlay_timing.md",
            )
        )
    return out


def _verdict(cpu, wall, limit):
    if cpu > limit:
        return "NOT met"
    if wall is not None and wall > limit:
        return "met in CPU time; in wall time not on the loaded machine"
    return "met"


def markdown(data):
    """The report's section: one row per scene and situation."""
    if not data:
        return []
    meta = data["meta"]
    load_avg = ", ".join(f"{v:.1f}" for v in meta.get("load_average", []))
    L = ["## 3c. Overlay draw time (real Blender GUI)\n"]
    L.append(
        "Not measured by bench/run.py: `scripts/gui_session.py --mode bench` in the real Blender "
        f"{meta.get('blender', '4.3')} GUI (Xvfb 1600x900, software OpenGL) on {meta['date']}, commit "
        f"{meta['commit']}, load average {load_avg} on 2 shared cores; committed as "
        "bench/overlay_timing.json (bench/overlay_timing.md). The time is the draw callback's Python time "
        "outside the gpu draw calls (batch.draw, blf.draw: under software OpenGL the rasteriser runs inside "
        "them): as CPU time of Blender's main thread, and as wall time, which on this shared machine also "
        "counts the moments the thread waited for a core. The target of issue 11 is <= 4 ms with 30 "
        "snapped lines, edge points and a lens, <= 10 ms with 300 lines.\n"
    )
    header = [
        "scene",
        "situation",
        "frames",
        "Python CPU, median (p90)",
        "Python wall, median (p90)",
        "callback total, median",
        "target",
    ]
    rows = []
    for name, (label, limit) in SCENES.items():
        entry = data["scenes"].get(name)
        if not entry:
            continue
        for row, words in ROWS:
            py, wall = python_ms(entry, row), python_ms(entry, row, "wall")
            total = entry.get(row)
            if py is None or wall is None or not total:
                continue
            target = f"<= {limit:g} ms" if row != "rebuilt" else "(once per solve)"
            rows.append(
                [
                    label,
                    words,
                    str(total["frames"]),
                    f"{py[0]:.1f} ms ({py[1]:.1f})",
                    f"{wall[0]:.1f} ms ({wall[1]:.1f})",
                    f"{total['median_ms']:.1f} ms",
                    target,
                ]
            )
        before = entry.get("before")
        if before:
            words = "before issue 11 (built at every frame, a batch per colour run)"
            rows.append([label, words, str(before["frames"]), "", "", f"{before['median_ms']:.1f} ms", ""])
    L.append("| " + " | ".join(header) + " |")
    L.append("|" + "---|" * len(header))
    L.extend("| " + " | ".join(r) + " |" for r in rows)
    L.append("")
    return L
