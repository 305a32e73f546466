"""The renderer against independent truth: analytic centroids, depth order, visibility."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from opticap.model.camera import Camera
from opticap.synth.centroid import (
    ellipse_centre_norm,
    outline_norm,
    polygon_area_centroid,
    sphere_image_centroid,
)
from opticap.synth.render import (
    CameraRenderer,
    CameraStyle,
    RenderSettings,
    camera_style,
    capsule_hit_depth,
    sphere_hit_depth,
)
from opticap.synth.rigs import look_at, preset_rig

DIAMETER = 0.04


@functools.cache
def camera(dist=(-0.28, 0.09, 0.0012, -0.0008, -0.012)) -> Camera:
    """A 720x480 camera 3.8 m from the volume centre (cached: renderers cache per camera)."""
    R, t = look_at([3.0, -2.0, 1.8], [0.0, 0.0, 1.0])
    K = np.array([[705.0, 0.0, 361.3], [0.0, 704.0, 238.7], [0.0, 0.0, 1.0]])
    return Camera("c", (720, 480), K, np.array(dist), R, t)


def spread_markers(cam: Camera, n: int, seed: int = 0) -> np.ndarray:
    """Markers at random depths whose images are far apart and inside the image."""
    rng = np.random.default_rng(seed)
    chosen: list[np.ndarray] = []
    while len(chosen) < n:
        p = rng.uniform([-1.0, -1.0, 0.2], [1.0, 1.0, 2.0])
        xy = cam.project(p[None])[0]
        if not cam.in_image(xy[None], margin=-15)[0]:
            continue
        if all(np.hypot(*(xy - cam.project(q[None])[0])) > 25 for q in chosen):
            chosen.append(p)
    return np.array(chosen)


def intensity_centroids(image, background, xy, radius_px, weight_fn):
    out = []
    for (x, y), r in zip(xy, radius_px, strict=True):
        half = int(np.ceil(r + 3))
        x0, y0 = int(round(x)) - half, int(round(y)) - half
        window = image[y0 : y0 + 2 * half + 1, x0 : x0 + 2 * half + 1].astype(float)
        bg = background[y0 : y0 + 2 * half + 1, x0 : x0 + 2 * half + 1] * 255.0
        w = weight_fn(window, bg)
        yy, xx = np.mgrid[y0 : y0 + 2 * half + 1, x0 : x0 + 2 * half + 1]
        out.append([(w * xx).sum() / w.sum(), (w * yy).sum() / w.sum()])
    return np.array(out)


def test_polygon_centroid_of_ellipse_equals_closed_form_conic_centre():
    rng = np.random.default_rng(3)
    centres = rng.uniform([-1.5, -1.0, 2.0], [1.5, 1.0, 5.0], size=(50, 3))
    outline = outline_norm(centres, 0.02, 2048)
    _, centroid = polygon_area_centroid(outline)
    assert np.max(np.abs(centroid - ellipse_centre_norm(centres, 0.02))) * 700 < 1e-6


def test_sphere_centroid_converges_with_outline_samples():
    cam = camera()
    P = spread_markers(cam, 20, seed=1)
    fine, area = sphere_image_centroid(cam, P, DIAMETER, 4096)
    coarse, _ = sphere_image_centroid(cam, P, DIAMETER, 256)
    assert np.max(np.abs(fine - coarse)) < 1e-4
    # Up to 4 m away a 40 mm marker is at least 7 px across at 720x480 with this lens.
    near = np.linalg.norm(P - cam.center_world, axis=1) <= 4.0
    assert near.sum() > 5
    assert np.min(2 * np.sqrt(area[near] / np.pi)) >= 7.0


@pytest.mark.parametrize("mode", ["ir", "colour"])
def test_rendered_blob_centroid_within_005_px_of_analytic(mode):
    cam = camera()
    settings = RenderSettings(mode=mode, noise_sigma=0.0, distractors=0)
    renderer = CameraRenderer(cam, settings, CameraStyle(vignetting=0.0))
    P = spread_markers(cam, 30)
    image, truth = renderer.render(P[None])
    assert np.all(truth.visible_fraction > 0.98)
    radius = np.sqrt(truth.area_px / np.pi)
    bg = renderer._background
    if mode == "ir":
        found = intensity_centroids(image, bg[..., 0], truth.xy_px, radius, lambda w, b: w - b)
    else:
        # Red minus blue rises with the orange marker's coverage (grey background: zero).
        found = intensity_centroids(
            image,
            bg[..., 2] - bg[..., 0],
            truth.xy_px,
            radius,
            lambda w, b: (w[..., 2] - w[..., 0]) - b,
        )
    err = np.hypot(*(found - truth.xy_px).T)
    assert np.max(err) < 0.05, f"max centroid error {np.max(err):.4f} px"


def test_drawn_area_matches_analytic_area():
    cam = camera()
    renderer = CameraRenderer(
        cam, RenderSettings(mode="ir", noise_sigma=0.0, distractors=0), CameraStyle()
    )
    P = spread_markers(cam, 10, seed=4)
    _, truth = renderer.render(P[None])
    assert np.allclose(truth.visible_fraction, 1.0, atol=0.01)


def test_markers_hide_each_other_in_depth_order():
    cam = camera(dist=(0, 0, 0, 0, 0))
    centre = cam.center_world
    target = np.array([0.0, 0.0, 1.0])
    ray = (target - centre) / np.linalg.norm(target - centre)
    near = centre + 3.0 * ray
    far = centre + 3.5 * ray  # straight behind the near marker: hidden
    side = far + 0.015 * np.cross(ray, [0, 0, 1]) / np.linalg.norm(np.cross(ray, [0, 0, 1]))
    renderer = CameraRenderer(
        cam, RenderSettings(mode="ir", noise_sigma=0.0, distractors=0), CameraStyle()
    )
    _, truth = renderer.render(np.array([[near, far]]))
    assert truth.visible_fraction[0] > 0.999
    assert truth.visible_fraction[1] < 0.001
    _, truth = renderer.render(np.array([[near, side]]))
    assert 0.05 < truth.visible_fraction[1] < 0.95  # partly hidden
    # Order does not matter: the same with the far one listed first.
    _, swapped = renderer.render(np.array([[side, near]]))
    assert swapped.visible_fraction[0] == pytest.approx(truth.visible_fraction[1], abs=1e-9)


def test_body_capsule_hides_markers_behind_it_only():
    cam = camera(dist=(0, 0, 0, 0, 0))
    centre = cam.center_world
    target = np.array([0.0, 0.0, 1.0])
    ray = (target - centre) / np.linalg.norm(target - centre)
    up = np.array([0.0, 0.0, 1.0])
    behind = target + 0.4 * ray
    in_front = target - 0.4 * ray
    capsule = np.array([[[target - 0.3 * up, target + 0.3 * up]]])
    renderer = CameraRenderer(
        cam, RenderSettings(mode="ir", noise_sigma=0.0, distractors=0), CameraStyle()
    )
    _, truth = renderer.render(
        np.array([[behind, in_front]]), capsule, np.array([0.1]), np.array([False])
    )
    assert truth.visible_fraction[0] < 0.001
    assert truth.visible_fraction[1] > 0.999


def test_visibility_agrees_with_a_depth_test_of_the_centre_ray():
    """Fully visible markers have a free line of sight; hidden ones have it blocked."""
    rig = preset_rig("ring-4", seed=2)
    cam = rig["cam1"]
    rng = np.random.default_rng(8)
    P = rng.uniform([-0.5, -0.5, 0.6], [0.5, 0.5, 1.6], size=(60, 3))
    caps = np.array([[[0.0, 0.0, 0.7], [0.0, 0.0, 1.5]], [[0.3, -0.2, 0.8], [-0.3, 0.2, 1.2]]])
    radii = np.array([0.15, 0.06])
    renderer = CameraRenderer(
        cam, RenderSettings(mode="ir", noise_sigma=0.0, distractors=0), CameraStyle()
    )
    _, truth = renderer.render(P[None], caps[None], radii, np.zeros(2, bool))
    # Independent depth test: the ray to each marker centre against capsules and other spheres.
    c = cam.world_to_cam(P)
    d = c / c[:, 2:3]
    own = np.linalg.norm(c, axis=1) * d[:, 2] / np.linalg.norm(d, axis=1)
    blocked = np.zeros(len(P), bool)
    ends = cam.world_to_cam(caps.reshape(-1, 3)).reshape(-1, 2, 3)
    for k in range(len(caps)):
        depth = capsule_hit_depth(
            d,
            np.repeat(ends[k, :1], len(P), 0),
            np.repeat(ends[k, 1:], len(P), 0),
            np.full(len(P), radii[k]),
        )
        blocked |= depth < own
    for j in range(len(P)):
        depth = sphere_hit_depth(d, np.repeat(c[j : j + 1], len(P), 0), DIAMETER / 2)
        depth[j] = np.inf
        blocked |= depth < own - DIAMETER / 2
    inside = cam.in_image(truth.xy_px, margin=-5)
    full = truth.visible_fraction > 0.99
    hidden = truth.visible_fraction < 0.01
    assert np.all(~blocked[full & inside])
    assert np.all(blocked[hidden & inside])
    assert (full & inside).sum() > 10 and (hidden & inside).sum() > 3


def test_ray_capsule_depth_matches_brute_force():
    rng = np.random.default_rng(5)
    d = np.column_stack([rng.uniform(-0.3, 0.3, (200, 2)), np.ones(200)])
    pa = np.tile([0.1, -0.2, 3.0], (200, 1))
    pb = np.tile([-0.1, 0.3, 3.4], (200, 1))
    r = np.full(200, 0.12)
    depth = capsule_hit_depth(d, pa, pb, r)
    # Brute force: march along each ray.
    ts = np.linspace(2.0, 4.0, 20001)
    for i in range(0, 200, 10):
        pts = d[i][None] * ts[:, None]
        ab = pb[i] - pa[i]
        s = np.clip((pts - pa[i]) @ ab / (ab @ ab), 0, 1)
        dist = np.linalg.norm(pts - (pa[i] + s[:, None] * ab), axis=1)
        inside = np.flatnonzero(dist <= r[i])
        expected = ts[inside[0]] if inside.size else np.inf
        assert depth[i] == pytest.approx(expected, abs=2e-4) or (
            np.isinf(expected) and np.isinf(depth[i])
        )


def test_render_is_deterministic_and_noise_is_seeded():
    cam = camera()
    P = spread_markers(cam, 5)
    settings = RenderSettings(mode="colour", noise_sigma=3.0)
    a, _ = CameraRenderer(cam, settings, CameraStyle(), seed=3).render(P[None])
    b, _ = CameraRenderer(cam, settings, CameraStyle(), seed=3).render(P[None])
    c, _ = CameraRenderer(cam, settings, CameraStyle(), seed=4).render(P[None])
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_motion_blur_stretches_and_truth_is_mid_exposure():
    cam = camera()
    settings = RenderSettings(mode="ir", noise_sigma=0.0, distractors=0)
    renderer = CameraRenderer(cam, settings, CameraStyle(vignetting=0.0))
    start = np.array([0.0, 0.0, 1.0])
    motion = np.array([0.2, 0.0, 0.0])  # 20 cm during the exposure: strong blur
    samples = start + np.linspace(-0.5, 0.5, 9)[:, None] * motion
    image, truth = renderer.render(samples[:, None, :])
    assert np.allclose(truth.xy_px[0], cam.project(start[None])[0], atol=0.05)
    mask = image > 40
    ys, xs = np.nonzero(mask)
    # The streak is much longer than wide.
    assert (xs.max() - xs.min()) > 1.8 * (ys.max() - ys.min())


def test_interlaced_frame_shows_two_field_positions():
    cam = camera()
    renderer = CameraRenderer(
        cam,
        RenderSettings(mode="ir", noise_sigma=0.0, distractors=0, interlaced=True),
        CameraStyle(vignetting=0.0),
    )
    start = np.array([0.0, 0.0, 1.0])
    step = np.array([0.08, 0.0, 0.0])  # moves 8 cm between the fields
    image, truth = renderer.render(
        np.stack([start - step / 2, start + step / 2])[:, None, :], truth_world=start[None]
    )
    even = np.nonzero(image[0::2] > 128)
    odd = np.nonzero(image[1::2] > 128)
    shift = abs(np.mean(odd[1]) - np.mean(even[1]))
    expected = abs(np.diff(cam.project(np.stack([start - step / 2, start + step / 2]))[:, 0]))
    assert shift == pytest.approx(float(expected[0]), rel=0.1)
    # The truth is the frame time, between the fields.
    assert np.allclose(truth.xy_px[0], cam.project(start[None])[0], atol=0.05)


def test_ir_reflections_are_static_bright_blobs():
    import cv2

    cam = camera()
    settings = RenderSettings(mode="ir", noise_sigma=1.0, distractors=4)
    style = camera_style(cam, settings, seed=3)
    renderer = CameraRenderer(cam, settings, style)
    empty = np.full((1, 1, 3), np.nan)
    first, _ = renderer.render(empty)
    second, _ = renderer.render(empty)
    n, _ = cv2.connectedComponents((first > 128).astype(np.uint8))
    assert n - 1 == 4  # four reflections, nothing else bright
    assert np.array_equal(first > 128, second > 128)  # static
    assert first.ndim == 2 and np.median(first) < 30  # dark background


def test_colour_distractors_and_per_camera_lighting():
    cam = camera()
    settings = RenderSettings(mode="colour", noise_sigma=0.0, distractors=3)
    a = camera_style(cam, settings, seed=1)
    b = camera_style(cam, settings, seed=2)
    assert a.gain != b.gain and a.tint_bgr != b.tint_bgr
    image, _ = CameraRenderer(cam, settings, a).render(np.full((1, 1, 3), np.nan))
    # Orange-ish room objects pass a loose orange test (red well above blue) and are
    # much bigger than a marker.
    orange = (image[..., 2].astype(int) - image[..., 0]) > 60
    import cv2

    _, _, stats, _ = cv2.connectedComponentsWithStats(orange.astype(np.uint8))
    areas = sorted(stats[1:, cv2.CC_STAT_AREA])
    assert len(areas) >= 2 and areas[-1] > 200
