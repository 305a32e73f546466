"""Draw docs/images/architecture.png: the pipeline's packages and the data passed between them.

    .venv/bin/python tools/architecture.py

The boxes are the stages (packages of ``src/opticap``), stacked as the imports
go: the entry points on top, the stages side by side, the data model and the
files at the bottom. The arrows are the pipeline's data, named by their types.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "images" / "architecture.png"

#: (x, y, width, height, title, modules, colour)
BOXES = {
    "calibrate": (
        0.2, 5.3, 2.8, 1.5, "calibrate/",
        "boards · detect · intrinsics\nwand · extrinsics\nbundle · floor", "#dbe9f6",
    ),
    "detect": (0.2, 3.0, 2.8, 1.5, "detect/", "colour · bright\nfilters · mask · run", "#dbe9f6"),
    "correspondence": (
        4.1, 3.0, 3.0, 1.5, "correspondence/",
        "match · triangulate\n(_match_kernels,\n_assignment)", "#e3f1df",
    ),
    "tracking": (8.2, 3.0, 2.4, 1.5, "tracking/", "track · gapfill\n(_track_kernels)", "#e3f1df"),
    "labelling": (11.7, 3.0, 2.6, 1.5, "labelling/", "label · rigid", "#e3f1df"),
    "outputs": (
        11.7, 5.3, 2.6, 1.5, "outputs/", "export · quality\nreport · plots\noverlay · viewer",
        "#fbe8d3",
    ),
    "entry": (
        4.1, 5.3, 6.5, 1.5, "entry points",
        "reconstruct (the whole job) · cli (opticap ...)\ndemo · evaluate (scores against truth)",
        "#f3f3f3",
    ),
    "model": (
        0.2, 0.4, 7.2, 1.6, "model/  (the ground floor)",
        "camera · rig · geometry · blobs · points\ntrajectories · markerset · table", "#eeeeee",
    ),
    "io": (
        7.7, 0.4, 6.6, 1.6, "io/",
        "frames (videos, image folders) · video\nrigfile · c3d · trc · axes", "#eeeeee",
    ),
}  # fmt: skip

#: (from, to, label, bend)
ARROWS = [
    ("calibrate", "entry", "Rig", 0.0),
    ("detect", "correspondence", "Blobs", 0.0),
    ("correspondence", "tracking", "FrameMatch", 0.0),
    ("tracking", "correspondence", "Predictions", 0.35),
    ("tracking", "labelling", "Trajectories", 0.0),
    ("labelling", "outputs", "Trajectories\n(named)", 0.0),
]


def main() -> None:
    fig, ax = plt.subplots(figsize=(14.5, 7.6), dpi=110)
    ax.set_xlim(0, 14.5)
    ax.set_ylim(0, 7.2)
    ax.axis("off")
    centre = {}
    for key, (x, y, w, h, title, modules, colour) in BOXES.items():
        ax.add_patch(
            FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.02,rounding_size=0.12",
                           facecolor=colour, edgecolor="#555555", linewidth=1.2)
        )  # fmt: skip
        ax.text(x + w / 2, y + h - 0.28, title, ha="center", va="center", fontsize=12,
                fontweight="bold", family="monospace")  # fmt: skip
        ax.text(x + w / 2, y + h / 2 - 0.2, modules, ha="center", va="center", fontsize=9,
                family="monospace", color="#333333")  # fmt: skip
        centre[key] = (x, y, w, h)

    def edge(a: str, b: str) -> tuple[tuple[float, float], tuple[float, float]]:
        xa, ya, wa, ha = centre[a]
        xb, yb, wb, hb = centre[b]
        if abs(ya - yb) < 0.1:  # side by side
            left = xa < xb
            return (xa + wa if left else xa, ya + ha / 2), (xb if left else xb + wb, yb + hb / 2)
        up = yb > ya
        return (xa + wa / 2, ya + ha if up else ya), (xb + wb / 2, yb if up else yb + hb)

    for a, b, label, bend in ARROWS:
        p, q = edge(a, b)
        if bend:
            p, q = (p[0], p[1] - 0.45), (q[0], q[1] - 0.45)
        ax.add_patch(
            FancyArrowPatch(p, q, arrowstyle="-|>", mutation_scale=16, linewidth=1.6,
                            color="#1f4e79", connectionstyle=f"arc3,rad={bend}")
        )  # fmt: skip
        mx, my = (p[0] + q[0]) / 2, (p[1] + q[1]) / 2
        if bend:  # below the curve
            ax.text(mx, my - 0.42, label, ha="center", va="top", fontsize=9, color="#1f4e79",
                    family="monospace")  # fmt: skip
        elif abs(p[1] - q[1]) < 0.01:  # above a level arrow
            ax.text(mx, my + 0.1, label, ha="center", va="bottom", fontsize=9, color="#1f4e79",
                    family="monospace")  # fmt: skip
        else:  # beside an upright one
            ax.text(mx + 0.12, my, label, ha="left", va="center", fontsize=9, color="#1f4e79",
                    family="monospace")  # fmt: skip
    ax.text(
        7.25, 2.25,
        "every stage stands on model/ and io/;  stages never import each other sideways,\n"
        "except tracking, which runs the matcher in its loop;  no stage imports synth/ "
        "(the synthetic world)",
        ha="center", va="center", fontsize=9, style="italic", color="#555555",
    )  # fmt: skip
    ax.text(0.2, 7.0, "opticap: the pipeline's packages and the data between them", fontsize=13,
            fontweight="bold")  # fmt: skip
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT, bbox_inches="tight")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
