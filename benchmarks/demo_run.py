"""The demo's run time, first (renders the take) and second (reuses it), and its viewer checked.

    .venv/bin/python benchmarks/demo_run.py                    # into a temporary folder
    .venv/bin/python benchmarks/demo_run.py --out opticap-demo --images docs/images

Runs ``opticap demo`` twice in a fresh folder (the first renders the take, the
second reuses it), prints each run's wall time and the figures it printed, then
opens the viewer it wrote in headless Chromium (Debian's ``chromium``, driven by
Playwright), steps to the middle frame and checks that each present marker is
drawn in its status colour where the page projects it. Last, it runs the library
calls (``detect_take``, ``track_take``, ``fill_gaps``, ``label``) on the demo's take
and checks that reconstruct's trajectories are theirs. ``--images`` also saves
the viewer's screenshot and the report's marker plot for the README.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PLOTTED = ["LFHD", "LWRA", "RKNE", "LTOE"]  # the README's plot


def run_demo(out: Path) -> tuple[float, str]:
    t0 = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "opticap", "demo", "--out", str(out)],
        capture_output=True,
        text=True,
        check=False,
        env={**os.environ, "COLUMNS": "200"},
    )
    seconds = time.perf_counter() - t0
    if done.returncode != 0:
        sys.exit(f"demo failed ({done.returncode}):\n{done.stderr[-3000:]}")
    return seconds, done.stdout


def check_viewer(viewer: Path, screenshot: Path | None) -> dict[str, object]:
    from playwright.sync_api import sync_playwright

    from opticap.outputs.viewer import HEADLESS_CHROMIUM_ARGS, find_chromium

    chromium = find_chromium()
    if chromium is None:
        return {"checked": False, "why": "no chromium"}
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=list(HEADLESS_CHROMIUM_ARGS))
        page = browser.new_page(viewport={"width": 1280, "height": 800}, device_scale_factor=1)
        page.goto(viewer.as_uri())
        page.wait_for_function("window.opticapViewer && window.opticapViewer.ready", timeout=60_000)
        n = page.evaluate("window.opticapViewer.nFrames")
        page.evaluate(f"window.opticapViewer.setFrame({n // 2})")
        if screenshot is not None:
            page.screenshot(path=str(screenshot))
        # The check: markers alone (trails, lines and labels may pass in front of them).
        for box in ("#show-trails", "#show-segments", "#show-labels"):
            page.uncheck(box)
        page.evaluate(f"window.opticapViewer.setFrame({n // 2})")
        marks = page.evaluate(
            "[...Array(window.opticapViewer.nMarkers).keys()].map(i => "
            "[window.opticapViewer.project(i), window.opticapViewer.markerColour(i)])"
        )
        png = page.locator("canvas").first.screenshot()
        browser.close()
    import cv2

    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
    drawn = present = 0
    for xy, colour in marks:
        if xy is None or colour is None:
            continue
        x, y = round(xy[0]), round(xy[1])
        if not (2 <= x < image.shape[1] - 2 and 2 <= y < image.shape[0] - 2):
            continue
        present += 1
        patch = image[y - 2 : y + 3, x - 2 : x + 3].reshape(-1, 3).astype(int)  # 5x5: labels, lines
        target = np.array(colour, dtype=float)
        target = target * 255 if target.max() <= 1.0 else target
        drawn += int(np.any(np.abs(patch - target).max(axis=1) <= 8))
    return {"checked": True, "frames": n, "markers_in_view": present, "drawn": drawn}


def same_as_library(folder: Path) -> dict[str, object]:
    """Whether reconstruct's trajectories of the demo take are the library calls' result."""
    from opticap.detect.colour import ColourSettings
    from opticap.detect.run import detect_take
    from opticap.io.rigfile import load_rig
    from opticap.labelling.label import LabelSettings, label
    from opticap.model.markerset import builtin_markerset
    from opticap.model.trajectories import Trajectories
    from opticap.tracking.gapfill import GapFillSettings, fill_gaps
    from opticap.tracking.track import track_take

    rig = load_rig(folder / "rig.toml")
    fps = float(json.loads((folder / "take" / "manifest.json").read_text())["fps"])
    blobs = detect_take(folder / "take" / "videos", dict.fromkeys(rig.names, ColourSettings()),
                        rig=rig, workers=2)  # fmt: skip
    tracks = track_take(blobs.with_undistortion(rig), rig, fps)
    filled = fill_gaps(tracks, GapFillSettings(max_gap_s=0.1))
    expected, _ = label(filled, builtin_markerset("cmu41"), LabelSettings(up=(0.0, 0.0, 1.0)))
    ours = Trajectories.load(folder / "reconstruct" / "trajectories.npz")
    same = (
        ours.marker_ids == expected.marker_ids
        and np.array_equal(ours.positions, expected.positions, equal_nan=True)
        and np.array_equal(ours.status, expected.status)
    )
    return {"same_as_library_calls": bool(same), "columns": ours.n_markers}


def printed_figures(text: str) -> dict[str, float]:
    """The demo's printed tracking and labelling figures against the truth."""
    flat = " ".join(text.split())  # the console folds long lines
    patterns = {
        "completeness": r"([\d.]+) % of the marker-frames seen by >= 2 cameras",
        "swaps": r"(\d+) identity swaps",
        "rms_world_mm": r"error ([\d.]+) mm RMS in the calibrated world",
        "rms_aligned_mm": r"\(([\d.]+) mm after rigid alignment",
        "label_wrong": r"on their true marker, (\d+) on another",
    }
    out = {}
    for key, pattern in patterns.items():
        found = re.search(pattern, flat)
        if found:
            out[key] = float(found.group(1))
    if "completeness" in out:
        out["completeness"] = round(out["completeness"] / 100, 5)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="demo folder (default: a temporary one)")
    parser.add_argument("--images", type=Path, help="save the viewer screenshot and a plot here")
    parser.add_argument("--keep", action="store_true", help="keep --out: the first run reuses it")
    args = parser.parse_args()
    folder = args.out or Path(tempfile.mkdtemp(prefix="opticap-demo-bench-"))
    if args.out is not None and folder.exists() and not args.keep:
        shutil.rmtree(folder)
    first, _ = run_demo(folder)
    second, text = run_demo(folder)
    print(text)
    viewer = folder / "reconstruct" / "viewer.html"
    shot = None
    if args.images is not None:
        args.images.mkdir(parents=True, exist_ok=True)
        shot = args.images / "viewer.png"
        from opticap.model.trajectories import Trajectories
        from opticap.outputs.plots import plot_marker_xyz

        labelled = Trajectories.load(folder / "reconstruct" / "trajectories.npz")
        plot_marker_xyz(labelled, args.images / "markers_xyz.png", markers=PLOTTED)
    check = check_viewer(viewer, shot)
    library = same_as_library(folder)
    result = {
        "date": time.strftime("%Y-%m-%d"),
        "first_run_s": round(first, 1),
        "second_run_s": round(second, 1),
        "printed": printed_figures(text),
        "viewer": check,
        "reconstruct": library,
    }
    print(json.dumps(result, indent=1))
    if check.get("checked") and check["drawn"] < check["markers_in_view"]:
        sys.exit("the viewer did not draw every marker in view")
    if not library["same_as_library_calls"]:
        sys.exit("reconstruct's trajectories differ from the library calls'")


if __name__ == "__main__":
    main()
