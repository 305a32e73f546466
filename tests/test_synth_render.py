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
    ORANGE_BGR,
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


# ---------------------------------------------------------------- lighting and rooms
@functools.cache
def side_camera() -> Camera:
    """A small distortion-free camera at (0, -2, 1) m looking along world +y (image x = world x)."""
    R, t = look_at([0.0, -2.0, 1.0], [0.0, 0.0, 1.0])
    K = np.array([[300.0, 0.0, 59.5], [0.0, 300.0, 44.5], [0.0, 0.0, 1.0]])
    return Camera("side", (120, 90), K, np.zeros(5), R, t)


def ball_centres(light: tuple[float, float, float] | None) -> tuple[np.ndarray, np.ndarray]:
    """Coverage- and brightness-weighted centres (px) of one ball 0.6 m in front of
    :func:`side_camera`, from its noise-free colour image.

    Per pixel, ``image - room = -a room + q orange`` (``a`` the ball's coverage, ``q``
    coverage times shading) is solved for ``a`` and ``q`` by least squares over the
    three channels.
    """
    cam = side_camera()
    settings = RenderSettings(noise_sigma=0.0, distractors=0, occluders=False, light_dir=light)
    renderer = CameraRenderer(cam, settings, CameraStyle(vignetting=0.0))
    image, _ = renderer.render(np.array([[[0.0, -1.4, 1.0]]]))
    room, _ = renderer.render(np.full((1, 1, 3), np.nan))
    ys, xs = np.nonzero(np.any(image != room, axis=2))
    pixel = image[ys, xs].astype(float) / 255.0
    bg = room[ys, xs].astype(float) / 255.0
    A = np.stack([-bg, np.broadcast_to(ORANGE_BGR, bg.shape)], axis=2)  # (N, 3, 2)
    AT = A.transpose(0, 2, 1)
    a, q = np.linalg.solve(AT @ A, (AT @ (pixel - bg)[..., None]))[..., 0].T
    xy = np.column_stack([xs, ys])
    return (a[:, None] * xy).sum(0) / a.sum(), (q[:, None] * xy).sum(0) / q.sum()


def test_a_light_from_one_side_moves_the_brightness_centre_not_the_outline():
    geo_head, bright_head = ball_centres(None)
    geo_side, bright_side = ball_centres((1.0, 0.0, 0.0))
    # The headlight is symmetric: the brightness centre is the ball's centre.
    assert np.allclose(bright_head, geo_head, atol=0.01)
    # A light from +x (image right): brighter on the right, by over a px on a 19 px ball.
    shift = bright_side - bright_head
    assert shift[0] > 1.0 and abs(shift[1]) < 0.02
    assert np.allclose(geo_side, geo_head, atol=0.02)
    # From +x and above (image up).
    _, bright_up = ball_centres((1.0, 0.0, 1.0))
    assert bright_up[0] - bright_head[0] > 0.5 and bright_up[1] - bright_head[1] < -0.5


def test_without_a_light_the_headlight_render_is_unchanged():
    cam = camera()
    P = spread_markers(cam, 5)
    images = []
    for settings in (
        RenderSettings(noise_sigma=2.0),
        RenderSettings(noise_sigma=2.0, light_dir=None, ambient=0.9, background="studio"),
    ):
        r = CameraRenderer(cam, settings, camera_style(cam, settings, 3), seed=1)
        images.append(r.render(P[None])[0])
    assert np.array_equal(images[0], images[1])
    # The direction's length does not matter; IR markers ignore the light.
    for mode in ("colour", "ir"):
        a, b, c = (
            CameraRenderer(
                cam, RenderSettings(mode=mode, light_dir=light), CameraStyle(), seed=1
            ).render(P[None])[0]
            for light in ((1.0, -2.0, 0.5), (2.0, -4.0, 1.0), None)
        )
        assert np.array_equal(a, b)
        assert np.array_equal(a, c) == (mode == "ir")


def room_image(cam: Camera, background: str, seed: int = 3, **changes: object) -> np.ndarray:
    settings = RenderSettings(background=background, **changes)  # type: ignore[arg-type]
    renderer = CameraRenderer(cam, settings, camera_style(cam, settings, seed), seed=1)
    return renderer.render(np.full((1, 1, 3), np.nan))[0]


def test_dark_room_is_darker_than_the_studio():
    cam = camera()
    studio, dark = room_image(cam, "studio"), room_image(cam, "dark")
    assert dark.mean() < 0.45 * studio.mean()
    assert np.array_equal(room_image(cam, "dark", mode="ir"), room_image(cam, "studio", mode="ir"))


def test_cluttered_room_is_seeded_static_and_not_orange():
    import cv2

    from opticap.detect.colour import ColourDetector

    cam = preset_rig("seed-2cam")["left"]
    studio = room_image(cam, "studio", distractors=0, noise_sigma=0.0)
    cluttered = room_image(cam, "cluttered", distractors=0, noise_sigma=0.0)
    assert np.mean(np.any(cluttered != studio, axis=2)) > 0.05
    assert np.array_equal(cluttered, room_image(cam, "cluttered", distractors=0, noise_sigma=0.0))
    assert not np.array_equal(
        cluttered, room_image(cam, "cluttered", seed=4, distractors=0, noise_sigma=0.0)
    )
    detector = ColourDetector()
    for seed in (3, 4, 5):
        frame = room_image(cam, "cluttered", seed=seed, distractors=0)
        y, u, v = cv2.split(cv2.cvtColor(frame, cv2.COLOR_BGR2YUV))
        assert len(detector.detect_planes(y, u, v, full_range=True).x) == 0


def test_clutter_colours_are_muted():
    from opticap.synth.room import CLUTTER_COLUMNS, CLUTTER_MAX_CHROMA, random_clutter

    rng = np.random.default_rng(0)
    bgr = np.vstack([random_clutter(rng, (720, 480))[:, 6:] for _ in range(50)])
    assert len(CLUTTER_COLUMNS) == 9
    b, g, r = bgr.T
    y = 0.299 * r + 0.587 * g + 0.114 * b
    u, v = 0.492 * (b - y), 0.877 * (r - y)
    assert np.all(np.hypot(u, v) <= CLUTTER_MAX_CHROMA + 1e-9)
    # The orange test needs U < -0.15 and V > 0.15 at once: every colour stays over 0.1 away.
    assert np.all(np.hypot(np.maximum(u + 0.15, 0), np.maximum(0.15 - v, 0)) > 0.1)


@pytest.mark.parametrize(
    ("changes", "needle"),
    [
        ({"light_dir": (0.0, 0.0, 0.0)}, "light_dir"),
        ({"light_dir": (np.nan, 0.0, 1.0)}, "light_dir"),
        ({"light_dir": (np.inf, 0.0, 1.0)}, "light_dir"),
        ({"light_dir": (1.0, 0.0)}, "light_dir"),
        ({"light_dir": "up"}, "light_dir"),
        ({"light_dir": "123"}, "light_dir"),
        ({"ambient": -0.1}, "ambient"),
        ({"ambient": 1.5}, "ambient"),
        ({"ambient": float("nan")}, "ambient"),
        ({"background": "forest"}, "background"),
    ],
)
def test_bad_light_and_room_settings_name_the_field(changes, needle):
    with pytest.raises(ValueError, match=needle):
        RenderSettings(**changes)


def test_light_direction_is_kept_as_three_floats():
    s = RenderSettings(light_dir=[0, 3, 4])  # type: ignore[arg-type]
    assert s.light_dir == (0.0, 3.0, 4.0)
    assert np.allclose(s.light_unit, [0.0, 0.6, 0.8])
    assert RenderSettings().light_unit is None
