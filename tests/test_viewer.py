"""Tests of the HTML viewer: its data, the page's file, and the page drawn in headless Chromium."""

from __future__ import annotations

import base64
import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from opticap.errors import DataFileError, OpticapError
from opticap.model.markerset import parse_markerset
from opticap.model.rig import Rig, WorldFrame
from opticap.model.trajectories import Status, Trajectories
from opticap.outputs.viewer import (
    DEFAULT_MAX_FRAMES,
    HEADLESS_CHROMIUM_ARGS,
    STATUS_COLOURS,
    find_chromium,
    viewer_data,
    viewer_html,
    write_viewer,
)
from opticap.synth.rigs import seed_rig

FPS = 50.0
N_FRAMES = 30
FIRST_FRAME = 100
IDS = ("c_marker", "a_marker", "b_marker", "d_marker", "e_marker")
GAP = slice(10, 20)  # rows where e_marker is missing

MARKERSET_TOML = """
[markerset]
name = "test3"
units = "mm"

[reference]
a_marker = [0, 0, 1000]
b_marker = [100, 0, 1000]
c_marker = [250, 0, 1000]
unused = [0, 0, 0]

[[segments]]
name = "bar"
markers = ["a_marker", "b_marker", "c_marker", "unused"]
rigid = false
"""


def true_paths() -> np.ndarray:
    """(F, 5, 3) metres: five markers 0.35 m apart moving on straight lines in front of the rig."""
    t = np.arange(N_FRAMES) / FPS
    start = np.array(
        [[-0.7, 0.0, 1.0], [-0.35, 0.0, 1.3], [0.0, 0.0, 0.9], [0.35, 0.0, 1.3], [0.7, 0.0, 1.0]]
    )
    velocity = np.array(
        [[0.0, 0.0, 0.5], [0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, -0.5], [0.0, 0.0, 0.8]]
    )
    return start[None] + velocity[None] * t[:, None, None]


def small_take() -> Trajectories:
    pos = true_paths()
    status = np.full((N_FRAMES, len(IDS)), Status.MEASURED, dtype=np.uint8)
    status[10:, 1] = Status.PREDICTED
    status[:, 2] = Status.FILLED_SPLINE
    status[5:, 3] = Status.FILLED_RIGID
    status[GAP, 4] = Status.MISSING
    pos[GAP, 4] = np.nan
    return Trajectories.from_positions(
        pos, IDS, FPS, status, first_frame=FIRST_FRAME, labelled=True, metadata={"name": "walk"}
    )


def decode(data: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    f, m = data["n_frames"], len(data["marker_ids"])
    pos = np.frombuffer(base64.b64decode(data["positions_f32"]), dtype="<f4").reshape(f, m, 3)
    status = np.frombuffer(base64.b64decode(data["status_u8"]), dtype=np.uint8).reshape(f, m)
    return pos, status


# ---------------------------------------------------------------------------- the data


def test_data_holds_the_take() -> None:
    traj = small_take()
    data = viewer_data(traj)
    json.dumps(data, allow_nan=False)  # serialisable as strict JSON
    assert data["title"] == "walk"
    assert data["frame_rate"] == FPS and data["first_frame"] == FIRST_FRAME
    assert data["frame_step"] == 1 and data["n_frames"] == data["n_frames_total"] == N_FRAMES
    assert data["marker_ids"] == list(IDS) and data["labelled"] == [True] * 5
    assert data["note"] is None and data["cameras"] == [] and data["segments"] == []
    assert data["up"] == [0.0, 0.0, 1.0]
    assert data["trail_frames"] == 25  # 0.5 s at 50 Hz
    pos, status = decode(data)
    np.testing.assert_array_equal(status, traj.status)
    assert np.array_equal(np.isnan(pos), np.isnan(traj.positions))
    np.testing.assert_allclose(pos, traj.positions, atol=1e-6)  # float32: < 1 µm
    assert data["status_colours"]["MEASURED"] == list(STATUS_COLOURS[Status.MEASURED])
    assert data["legend"] == ["MEASURED", "PREDICTED", "FILLED_SPLINE", "FILLED_RIGID"]


def test_cameras_are_frusta_through_the_image_corners() -> None:
    rig = seed_rig(distortion=False)
    data = viewer_data(small_take(), rig=rig)
    assert [c["name"] for c in data["cameras"]] == ["left", "right"]
    for entry in data["cameras"]:
        cam = rig[entry["name"]]
        np.testing.assert_allclose(entry["centre"], cam.center_world, atol=1e-6)
        corners_world = np.asarray(entry["centre"]) + 2.0 * np.asarray(entry["corner_dirs"])
        np.testing.assert_allclose(cam.world_to_cam(corners_world)[:, 2], 2.0, atol=1e-5)
        w, h = cam.size
        expected = [[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]]
        np.testing.assert_allclose(cam.project(corners_world), expected, atol=1e-3)


def test_distorted_camera_corners_follow_the_lens() -> None:
    rig = seed_rig(distortion=True)
    (entry, *_) = viewer_data(small_take(), rig=rig)["cameras"]
    cam = rig[entry["name"]]
    corners_world = np.asarray(entry["centre"]) + np.asarray(entry["corner_dirs"])
    w, h = cam.size
    expected = [[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]]
    np.testing.assert_allclose(cam.project(corners_world), expected, atol=0.01)


def test_up_comes_from_the_rig_or_the_argument() -> None:
    base = seed_rig(distortion=False)
    rig = Rig(base.cameras, WorldFrame(definition="upright-board", up=(0.0, -2.0, 0.0)))
    assert viewer_data(small_take(), rig=rig)["up"] == [0.0, -1.0, 0.0]
    assert viewer_data(small_take(), rig=rig, up=(1, 0, 0))["up"] == [1.0, 0.0, 0.0]


def test_segments_are_a_spanning_tree_of_each_segment_by_name() -> None:
    ms = parse_markerset(MARKERSET_TOML, "test")
    data = viewer_data(small_take(), markerset=ms)
    # a-b 0.10 m, b-c 0.15 m, a-c 0.25 m: the tree is a-b, b-c; "unused" is no column.
    col = {name: j for j, name in enumerate(IDS)}
    expected = sorted(
        sorted(p) for p in [(col["a_marker"], col["b_marker"]), (col["b_marker"], col["c_marker"])]
    )
    assert data["segments"] == expected
    assert data["markerset"] == "test3"


def test_unlabelled_take_gets_no_segment_lines(caplog: pytest.LogCaptureFixture) -> None:
    ms = parse_markerset(MARKERSET_TOML, "test")
    traj = Trajectories.from_positions(np.zeros((2, 2, 3)), ["T0001", "T0002"], FPS)
    with caplog.at_level("WARNING", logger="opticap.outputs.viewer"):
        data = viewer_data(traj, markerset=ms)
    assert data["segments"] == []
    assert "no segment lines" in caplog.text


def test_long_takes_are_decimated_evenly() -> None:
    traj = small_take()
    data = viewer_data(traj, max_frames=10)
    assert data["frame_step"] == 3 and data["n_frames"] == 10 and data["n_frames_total"] == 30
    pos, status = decode(data)
    np.testing.assert_array_equal(status, traj.status[::3])
    np.testing.assert_allclose(pos, traj.positions[::3], atol=1e-6)
    assert data["trail_frames"] == 8  # 0.5 s = 25 frames = 8 shown frames
    assert "one frame in 3" in data["note"] and "10 of 30" in data["note"]
    assert viewer_data(traj, max_frames=30)["frame_step"] == 1
    assert viewer_data(traj, max_frames=29)["frame_step"] == 2
    assert DEFAULT_MAX_FRAMES >= 10_000


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"max_frames": 0}, "max_frames: expected a positive integer"),
        ({"max_frames": 2.5}, "max_frames: expected a positive integer"),
        ({"max_frames": True}, "max_frames: expected a positive integer"),
        ({"up": (0, 0, 0)}, "up: expected a non-zero vector"),
        ({"up": (0, 1)}, "up: expected a non-zero vector"),
        ({"rig": "rig.toml"}, "rig: expected a Rig"),
        ({"markerset": "seed10"}, "markerset: expected a MarkerSet"),
    ],
)
def test_bad_arguments_are_one_line_errors(kwargs: dict[str, Any], message: str) -> None:
    with pytest.raises(OpticapError, match=re.escape(message)):
        viewer_data(small_take(), **kwargs)


def test_bad_take_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(OpticapError, match="traj: expected Trajectories, got ndarray"):
        write_viewer(tmp_path / "v.html", np.zeros((3, 1, 3)))  # type: ignore[arg-type]
    with pytest.raises(OpticapError, match="traj: no frames"):
        write_viewer(tmp_path / "v.html", Trajectories.empty(["T0001"], FPS))
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------- the file


def page_data(text: str) -> dict[str, Any]:
    found = re.search(
        r'<script type="application/json" id="opticap-data">(.*?)</script>', text, re.DOTALL
    )
    assert found is not None
    loaded: dict[str, Any] = json.loads(found.group(1))
    return loaded


def test_file_is_one_self_contained_page(tmp_path: Path) -> None:
    path = tmp_path / "take.html"
    path.write_text("old")
    out = write_viewer(path, small_take(), rig=seed_rig(), title="A <b>&</b> take")
    assert out == path
    assert [p.name for p in tmp_path.iterdir()] == ["take.html"]  # replaced, no temporary left
    text = path.read_text("utf-8")
    assert text.startswith("<!DOCTYPE html>")
    assert "<title>A &lt;b&gt;&amp;&lt;/b&gt; take</title>" in text
    assert "OPTICAP_THREE" in text and "window.opticapViewer" in text
    assert len(re.findall(r"^<script\b", text, re.MULTILINE)) == 4  # error, three, data, viewer
    assert not re.search(r"<script[^>]*\bsrc=|<link[^>]*stylesheet", text)
    assert "__OPTICAP_" not in text
    assert 600_000 < len(text) < 1_500_000
    assert page_data(text)["title"] == "A <b>&</b> take"


def test_marker_names_cannot_break_out_of_the_script(tmp_path: Path) -> None:
    ids = ["</script><script>alert(1)</script>", "<!--x"]
    traj = Trajectories.from_positions(np.zeros((2, 2, 3)), ids, FPS)
    text = write_viewer(tmp_path / "v.html", traj).read_text("utf-8")
    assert text.count("</script>") == 4
    assert page_data(text)["marker_ids"] == ids


def test_unwritable_folder_is_a_data_file_error(tmp_path: Path) -> None:
    with pytest.raises(DataFileError, match="cannot write"):
        write_viewer(tmp_path / "missing" / "v.html", small_take())


def test_html_from_data_alone() -> None:
    data = viewer_data(small_take(), max_frames=7)
    text = viewer_html(data)
    assert page_data(text) == data


# ---------------------------------------------------------------------------- in a browser


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="Python playwright is not installed"
    )
    exe = find_chromium()
    if exe is None:
        pytest.skip(
            "no Chromium found (chromium, chromium-browser, google-chrome, $OPTICAP_CHROMIUM)"
        )
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe, args=list(HEADLESS_CHROMIUM_ARGS), headless=True)
        try:
            yield b
        finally:
            b.close()


def neighbourhood(image_rgb: np.ndarray, xy: list[float], half: int) -> np.ndarray:
    """(K, 3) int: the pixels within ``half`` px of ``xy`` (CSS px = image px at scale 1)."""
    x, y = round(xy[0]), round(xy[1])
    patch = image_rgb[y - half : y + half + 1, x - half : x + half + 1]
    return patch.reshape(-1, 3).astype(int)


def test_page_draws_markers_where_it_says(tmp_path: Path, browser: Any) -> None:
    traj = small_take()
    ms = parse_markerset(MARKERSET_TOML, "test")
    path = write_viewer(tmp_path / "take.html", traj, rig=seed_rig(), markerset=ms)

    page = browser.new_page(viewport={"width": 960, "height": 640}, device_scale_factor=1)
    requests: list[str] = []
    errors: list[str] = []
    page.on("request", lambda r: requests.append(r.url))
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    try:
        page.goto(path.as_uri())
        page.wait_for_function("window.opticapViewer && window.opticapViewer.ready", timeout=20_000)
        viewer = "window.opticapViewer"
        assert page.evaluate(f"{viewer}.nFrames") == N_FRAMES
        readout = page.locator("#readout")
        assert readout.inner_text().startswith(f"frame {FIRST_FRAME} ")
        start = page.evaluate(f"[0, 1, 2, 3, 4].map(i => {viewer}.project(i))")
        assert all(xy is not None for xy in start)

        # step the slider as a user would: a new value and an input event, then a key
        slider = page.locator("#slider")
        slider.evaluate(
            "(el, v) => { el.value = v; el.dispatchEvent(new Event('input', {bubbles: true})); }",
            "14",
        )
        slider.focus()
        page.keyboard.press("ArrowRight")
        assert page.evaluate(f"{viewer}.frame()") == 15
        assert readout.inner_text().startswith(f"frame {FIRST_FRAME + 15} ")
        assert f"{(FIRST_FRAME + 15) / FPS:.3f} s" in readout.inner_text()

        xy = page.evaluate(f"[0, 1, 2, 3, 4].map(i => {viewer}.project(i))")
        colours = page.evaluate(f"[0, 1, 2, 3, 4].map(i => {viewer}.markerColour(i))")
        assert xy[4] is None and colours[4] is None  # e_marker is missing at row 15
        assert colours[:4] == [
            list(STATUS_COLOURS[s])
            for s in (Status.MEASURED, Status.PREDICTED, Status.FILLED_SPLINE, Status.FILLED_RIGID)
        ]
        # the markers moved on the screen between rows 0 and 15 (d_marker by 0.15 m)
        assert all(np.hypot(*np.subtract(a, b)) > 5 for a, b in zip(start[:4], xy[:4], strict=True))
        # where e_marker would be now, was last drawn, and was first drawn
        hidden_at = [
            page.evaluate(f"{viewer}.projectWorld", true_paths()[row, 4].tolist())
            for row in (15, 9, 0)
        ]

        canvas = page.locator("#view canvas")
        png = canvas.screenshot()
        image = cv2.cvtColor(
            cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB
        )
        box = canvas.bounding_box()
        assert image.shape[:2] == (round(box["height"]), round(box["width"]))
        for i in range(4):
            assert 10 < xy[i][0] < image.shape[1] - 10 and 10 < xy[i][1] < image.shape[0] - 10
            pixels = neighbourhood(image, xy[i], 1)
            close = np.all(np.abs(pixels - colours[i]) <= 8, axis=1)
            assert close.all(), (IDS[i], colours[i], pixels.tolist())
        drawn = np.array([list(c) for c in STATUS_COLOURS.values()])
        for where in hidden_at:
            pixels = neighbourhood(image, where, 4)
            near_status = np.abs(pixels[:, None, :] - drawn[None]).max(axis=2) <= 30
            assert not near_status.any(), f"the missing marker is drawn near {where}"

        # labels are marker names; the legend lists the four drawn statuses
        labels = page.locator("#labels .label:not(.camera):visible")
        assert labels.all_inner_texts() == list(IDS[:4])  # not the missing e_marker
        assert page.locator("#labels .label.camera").all_inner_texts() == ["left", "right"]
        assert page.locator("#legend > div").count() == 4

        # play advances the frames; pause stops them
        page.locator("#play").click()
        page.wait_for_function(f"{viewer}.frame() !== 15", timeout=5_000)
        page.locator("#play").click()
        stopped = page.evaluate(f"{viewer}.frame()")
        page.wait_for_timeout(150)
        assert page.evaluate(f"{viewer}.frame()") == stopped
    finally:
        page.close()
    assert errors == []
    assert requests and all(url.startswith(("file:", "data:")) for url in requests), requests


def test_a_name_that_is_not_html_is_refused(tmp_path: Path) -> None:
    with pytest.raises(OpticapError, match=r"take\.html\.gz: the viewer is an HTML file"):
        write_viewer(tmp_path / "take.html.gz", small_take())
    assert list(tmp_path.iterdir()) == []
