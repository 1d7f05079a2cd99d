"""Synthetic renderer and camera model: exact boxes against an independent pinhole model,
occlusion, determinism, artefacts that leave boxes alone, and the floor-point inverse."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from alpha_n_daemon.detection.camera_model import CameraConfig, CameraModel
from alpha_n_daemon.detection.training.datasets import load_voc
from alpha_n_daemon.detection.training.synth import (
    Door,
    Obstacle,
    SceneStyle,
    SyntheticDataset,
    Wall,
    generate_dataset,
    random_scene,
    render_view,
)

PLAIN = SceneStyle(contact_shadow=0.0)  # no artefacts, no shadows: pixels = geometry


def pinhole(points_robot: np.ndarray, height: float = 0.2, pitch_deg: float = 5.0,
            hfov_deg: float = 62.2, width: int = 320, image_height: int = 240) -> np.ndarray:
    """Independent reference projection (robot frame x fwd, y left, z up -> pixels)."""
    f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
    th = math.radians(pitch_deg)
    x, y, z = points_robot[:, 0], points_robot[:, 1], points_robot[:, 2] - height
    right = -y
    down = -math.sin(th) * x - math.cos(th) * z
    fwd = math.cos(th) * x - math.sin(th) * z
    return np.column_stack([width / 2 + f * right / fwd, image_height / 2 + f * down / fwd])


def box_corners(cx: float, cy: float, yaw: float, size: tuple[float, float, float]) -> np.ndarray:
    length, width, height = size
    c, s = math.cos(yaw), math.sin(yaw)
    out = []
    for a in (-0.5, 0.5):
        for b in (-0.5, 0.5):
            for z in (0.0, height):
                lx, ly = a * length, b * width
                out.append((cx + c * lx - s * ly, cy + s * lx + c * ly, z))
    return np.array(out)


# ----------------------------------------------------------------------------- camera model


def test_camera_defaults_and_independent_projection() -> None:
    cam = CameraModel.default()
    assert (cam.width, cam.height) == (320, 240)
    assert cam.vfov_deg == pytest.approx(48.7, abs=0.2)  # Pi camera v2: 62.2 x 48.8
    pts = np.array([[1.0, 0.3, 0.0], [2.5, -0.7, 0.5], [4.0, 0.0, 0.2], [0.6, 0.1, 0.05]])
    uv, depth = cam.project_robot(pts)
    np.testing.assert_allclose(uv, pinhole(pts), atol=1e-9)
    # A floor point straight ahead at distance d sits atan(h/d) below the horizontal.
    d = 1.7
    _, v = cam.project_point(d, 0.0, 0.0)
    expected_v = 120 + cam.fy * math.tan(math.atan(0.2 / d) - math.radians(5))
    assert v == pytest.approx(expected_v, abs=1e-9)
    assert cam.project_point(-1.0, 0.0, 0.0) is None


@pytest.mark.parametrize("pitch", [0.0, 5.0, 20.0])
@pytest.mark.parametrize("offset", [0.0, 0.12])
def test_ground_point_round_trip(pitch: float, offset: float) -> None:
    cam = CameraModel(CameraConfig(pitch_deg=pitch, forward_offset_m=offset))
    for dist, bearing in [(0.8, 0.0), (1.5, 0.3), (3.0, -0.4), (5.0, 0.1)]:
        x, y = dist * math.cos(bearing), dist * math.sin(bearing)
        uv = cam.project_point(x, y, 0.0)
        assert uv is not None
        back = cam.ground_point_from_pixel(*uv)
        assert back is not None
        assert back[0] == pytest.approx(dist, rel=1e-9)
        assert back[1] == pytest.approx(bearing, abs=1e-9)
        # Vectorised form agrees; bearing is positive to the left (u < cx).
        d_arr, b_arr = cam.ground_points_from_pixels(np.array([uv[0]]), np.array([uv[1]]))
        assert d_arr[0] == pytest.approx(dist, rel=1e-9)
        assert b_arr[0] == pytest.approx(bearing, abs=1e-9)
        if bearing > 0:
            assert uv[0] < cam.cx
    # At or above the horizon the ray never meets the floor.
    assert cam.ground_point_from_pixel(100.0, cam.horizon_v - 0.5) is None
    far, _ = cam.ground_points_from_pixels(np.array([5.0]), np.array([cam.horizon_v - 3]))
    assert np.isnan(far[0])


def test_bearing_of_column_at_horizon() -> None:
    cam = CameraModel(CameraConfig(pitch_deg=8.0))
    for bearing in (-0.5, -0.1, 0.0, 0.2, 0.45):
        # A far point at lens height projects onto the horizon row.
        u, v = cam.project_point(10 * math.cos(bearing), 10 * math.sin(bearing), 0.2)
        assert v == pytest.approx(cam.horizon_v, abs=1e-9)
        assert cam.bearing_of_column(u) == pytest.approx(bearing, abs=1e-9)
    r0 = cam.forward_distance_of_row(200.5)
    d, b = cam.ground_point_from_pixel(cam.cx, 200.5)  # type: ignore[misc]
    assert r0 == pytest.approx(d, rel=1e-9) and b == pytest.approx(0.0, abs=1e-12)


def test_camera_config_rejects_nonsense() -> None:
    with pytest.raises(ValueError):
        CameraConfig(hfov_deg=0.0)
    with pytest.raises(ValueError):
        CameraConfig(height_m=-0.1)
    with pytest.raises(ValueError):
        CameraConfig(heigth_m=0.2)  # typo: unknown key


# ----------------------------------------------------------------------------- exact boxes


def test_single_box_matches_projected_vertices_and_pixels() -> None:
    cam = CameraModel.default()
    size = (0.5, 0.35, 0.3)
    ob = Obstacle("box", 2.0, 0.15, yaw=0.4, size=size)
    frame = render_view(cam, (0.0, 0.0, 0.0), [], [ob], PLAIN)
    assert frame.labels == ["box"]
    uv = pinhole(box_corners(2.0, 0.15, 0.4, size))
    expected = np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])
    np.testing.assert_allclose(frame.boxes[0], expected, atol=1e-3)
    assert not frame.truncated[0] and frame.visible_fractions[0] == pytest.approx(1.0)
    # Pixels: the instance mask and the changed pixels both fill the box to within a pixel.
    assert frame.instance_ids.tolist() == [1]  # no walls: obstacle 0 is id 1
    ys, xs = np.nonzero(frame.instance_mask == 1)
    got = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float)
    np.testing.assert_allclose(got, expected, atol=1.0)
    empty = render_view(cam, (0.0, 0.0, 0.0), [], [], PLAIN)
    ys, xs = np.nonzero(np.any(frame.image != empty.image, axis=2))
    got = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float)
    np.testing.assert_allclose(got, expected, atol=1.0)
    # Ground truth geometry: nearest footprint point and centre bearing.
    nearest_corner = np.hypot(*box_corners(2.0, 0.15, 0.4, size)[:, :2].T).min()
    assert frame.distances[0] == pytest.approx(nearest_corner, abs=1e-5)
    assert frame.bearings[0] == pytest.approx(math.atan2(0.15, 2.0), abs=1e-6)


def test_box_in_a_moved_and_turned_world() -> None:
    # Same relative geometry, robot elsewhere: the box must not change.
    cam = CameraModel.default()
    ob = Obstacle("box", 2.0, 0.15, yaw=0.4, size=(0.5, 0.35, 0.3))
    ref = render_view(cam, (0.0, 0.0, 0.0), [], [ob], PLAIN)
    h = 2.1
    c, s = math.cos(h), math.sin(h)
    x, y = 5 + c * 2.0 - s * 0.15, -3 + s * 2.0 + c * 0.15
    moved = Obstacle("box", x, y, yaw=0.4 + h, size=(0.5, 0.35, 0.3))
    got = render_view(cam, (5.0, -3.0, h), [], [moved], PLAIN)
    np.testing.assert_allclose(got.boxes, ref.boxes, atol=1e-3)


def test_border_truncation_clips_box() -> None:
    cam = CameraModel.default()
    ob = Obstacle("box", 1.2, 0.75, yaw=0.0, size=(0.4, 0.4, 0.4))  # straddles the left edge
    f = render_view(cam, (0.0, 0.0, 0.0), [], [ob], PLAIN)
    assert f.labels == ["box"] and f.truncated[0]
    uv = pinhole(box_corners(1.2, 0.75, 0.0, (0.4, 0.4, 0.4)))
    assert uv[:, 0].min() < 0
    expected = [0.0, uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()]
    np.testing.assert_allclose(f.boxes[0], expected, atol=1e-3)


def test_object_beside_and_behind_the_lens_is_clipped_not_crashing() -> None:
    cam = CameraModel.default()
    ob = Obstacle("chair", 0.1, 0.3, yaw=0.3)  # partly behind the camera plane
    f = render_view(cam, (0.0, 0.0, 0.0), [], [ob], PLAIN)
    assert np.all(f.boxes >= 0) and np.all(f.boxes[:, 2] <= 320) and np.all(f.boxes[:, 3] <= 240)
    behind = render_view(cam, (0.0, 0.0, 0.0), [], [Obstacle("box", -2.0, 0.0)], PLAIN)
    assert len(behind) == 0


# ----------------------------------------------------------------------------- occlusion


def test_hidden_object_is_dropped_and_partial_one_clipped() -> None:
    cam = CameraModel.default()
    front = Obstacle("box", 1.2, 0.0, size=(0.4, 0.6, 0.5))
    hidden = Obstacle("box", 2.5, 0.0, size=(0.3, 0.3, 0.25))  # entirely behind `front`
    f = render_view(cam, (0.0, 0.0, 0.0), [], [front, hidden], PLAIN)
    assert f.source_indices.tolist() == [0]
    assert not np.any(f.instance_mask == 2)
    # Shift it left so about half peeks out past front's near left corner (1.0, 0.3), which
    # hides bearings up to atan(0.3): at x = 2.5 that is y = 0.75.
    peek = Obstacle("box", 2.5, 0.75, size=(0.3, 0.3, 0.25))
    f2 = render_view(cam, (0.0, 0.0, 0.0), [], [front, peek], PLAIN)
    assert sorted(f2.source_indices.tolist()) == [0, 1]
    k = f2.source_indices.tolist().index(1)
    assert 0.3 <= f2.visible_fractions[k] < 0.95
    alone = render_view(cam, (0.0, 0.0, 0.0), [], [peek], PLAIN)
    front_box = f2.boxes[f2.source_indices.tolist().index(0)]
    assert f2.boxes[k][0] == pytest.approx(alone.boxes[0][0], abs=1e-3)  # left edge is free
    assert f2.boxes[k][2] < alone.boxes[0][2] - 2  # right edge ends where `front` begins
    # ... which, as its near edge leans with the camera pitch, is a little right of the
    # front box's top-left corner; and exactly where the visible pixels stop.
    assert front_box[0] <= f2.boxes[k][2] <= front_box[0] + 3
    assert f2.boxes[k][2] == np.nonzero(f2.instance_mask == 2)[1].max() + 1


def test_wall_hides_object_behind_it_but_not_through_a_door() -> None:
    cam = CameraModel.default()
    wall = Wall(2.0, -3.0, 2.0, 3.0)
    ob = Obstacle("bin", 3.0, 0.0)
    assert len(render_view(cam, (0.0, 0.0, 0.0), [wall], [ob], PLAIN, annotate=["bin"])) == 0
    # Painter's order must not depend on the list order either.
    assert len(render_view(cam, (0.0, 0.0, 0.0), [], [ob], PLAIN)) == 1
    f = render_view(cam, (0.0, 0.0, 0.0), [wall], [ob], PLAIN, annotate=["door"])
    assert f.labels == []
    door_wall = Wall(2.0, -3.0, 2.0, 3.0, doors=(Door(offset_m=2.5, width_m=1.0),))
    fd = render_view(cam, (0.0, 0.0, 0.0), [door_wall], [], PLAIN)
    assert fd.labels == ["door"] and fd.source_kinds == ["door"]
    assert fd.source_indices.tolist() == [0]
    # The door (with its 6 cm frame) spans y in [-0.56, 0.56] at x = 2, z up to 2.06 m.
    # Its top is above the image and (camera pitched down) its jambs lean outwards going up,
    # so the box's sides are where the jambs leave the image at v = 0.
    xs = []
    for y in (-0.56, 0.56):
        (ub, vb), (ut, vt) = pinhole(np.array([[2.0, y, 0.0], [2.0, y, 2.06]]))
        xs.append(ub + (0.0 - vb) * (ut - ub) / (vt - vb))
    bottom = pinhole(np.array([[2.0, 0.56, 0.0]]))[0, 1]
    np.testing.assert_allclose(fd.boxes[0], [min(xs), 0.0, max(xs), bottom], atol=1e-3)
    assert fd.truncated[0]


# ----------------------------------------------------------------------------- artefacts


def test_motion_blur_noise_jpeg_change_image_not_boxes() -> None:
    cam = CameraModel.default()
    obs = [Obstacle("person_legs", 1.5, 0.2, yaw=1.0), Obstacle("cone", 2.5, -0.5)]
    walls = [Wall(-1, 1.2, 8, 1.2), Wall(-1, -1.2, 8, -1.2)]
    sharp = render_view(cam, (0.0, 0.0, 0.0), walls, obs, PLAIN)
    blurred_style = SceneStyle(contact_shadow=0.0, motion_blur_px=7.0, motion_blur_angle_deg=90.0)
    blurred = render_view(cam, (0.0, 0.0, 0.0), walls, obs, blurred_style)
    diff = np.abs(blurred.image.astype(int) - sharp.image.astype(int))
    assert diff.mean() > 1.0
    # Vertical blur smooths along columns: vertical gradients drop.
    def vertical_gradient(img: np.ndarray) -> float:
        return float(np.abs(np.diff(img.astype(int), axis=0)).mean())

    assert vertical_gradient(blurred.image) < vertical_gradient(sharp.image)
    np.testing.assert_array_equal(blurred.boxes, sharp.boxes)
    assert blurred.labels == sharp.labels
    messy = SceneStyle(noise_sigma=6.0, jpeg_quality=40, gain=1.3, vignetting=0.4, gradient=0.3,
                       colour_cast=(0.9, 1.0, 1.1), contact_shadow=0.0)
    m = render_view(cam, (0.0, 0.0, 0.0), walls, obs, messy, np.random.default_rng(1))
    assert np.abs(m.image.astype(int) - sharp.image.astype(int)).mean() > 3.0
    np.testing.assert_array_equal(m.boxes, sharp.boxes)


def test_path_flags() -> None:
    cam = CameraModel.default()
    ahead = Obstacle("box", 1.5, 0.05)
    aside = Obstacle("bin", 2.5, 0.9)
    f = render_view(cam, (0.0, 0.0, 0.0), [], [ahead, aside], PLAIN)
    flags = dict(zip(f.source_indices.tolist(), f.in_path.tolist()))
    assert flags == {0: True, 1: False}
    assert f.path_blocked
    assert not render_view(cam, (0.0, 0.0, 0.0), [], [aside], PLAIN).path_blocked


# ----------------------------------------------------------------------------- datasets


def test_synthetic_dataset_is_deterministic_per_index() -> None:
    ds = SyntheticDataset(6, seed=11)
    late = ds[4]
    first = ds[2]
    again = SyntheticDataset(6, seed=11)[2]
    np.testing.assert_array_equal(first.image, again.image)
    np.testing.assert_array_equal(first.boxes, again.boxes)
    assert first.labels == again.labels
    np.testing.assert_array_equal(SyntheticDataset(6, seed=11)[4].image, late.image)
    other = SyntheticDataset(6, seed=12)[2]
    assert not np.array_equal(first.image, other.image)
    assert first.image.shape == (240, 320, 3) and first.image.dtype == np.uint8
    with pytest.raises(IndexError):
        ds[6]


CLASSES = ("box", "chair", "bin", "person_legs", "cone", "bag")


def test_random_scenes_mix_blocked_clear_and_empty() -> None:
    rng = np.random.default_rng(5)
    blocked = empty = 0
    n = 40
    cam = CameraModel.default()
    for _ in range(n):
        pose, walls, obstacles, style = random_scene(rng, CLASSES)
        assert walls
        if not obstacles:
            empty += 1
        f = render_view(cam, pose, walls, obstacles, style, rng)
        blocked += f.path_blocked
        assert f.boxes.shape == (len(f.labels), 4)
        assert np.all(f.boxes[:, 2] > f.boxes[:, 0]) and np.all(f.boxes[:, 3] > f.boxes[:, 1])
        assert set(f.labels) <= {*CLASSES, "door", "wall_corner"}
        # Every box holds its object's visible pixels and hugs them: OpenCV fills any pixel
        # a polygon reaches into, so pixels overshoot the exact edge by up to about 1 px.
        for box, kind, ident in zip(f.boxes, f.source_kinds, f.instance_ids):
            if kind == "corner":
                continue
            ys, xs = np.nonzero(f.instance_mask == ident)
            pixels = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float)
            np.testing.assert_allclose(box, pixels, atol=1.1)
    assert 0.3 * n <= blocked <= 0.7 * n
    assert 1 <= empty <= 0.3 * n
    with pytest.raises(ValueError, match="unknown classes"):
        random_scene(rng, ("sofa",))


def test_generate_dataset_round_trips_through_voc_loader(tmp_path: Path) -> None:
    classes = ("box", "chair", "person_legs", "door")
    summary = generate_dataset(
        tmp_path, 4, seed=3, classes=classes, image_size=(160, 120), image_format="png"
    )
    assert summary["n_images"] == 4
    samples = load_voc(tmp_path, image_set="all", classes=classes)
    ds = SyntheticDataset(4, seed=3, classes=classes, image_size=(160, 120))
    for s, i in zip(samples, range(4)):
        f = ds.frame(i)
        assert s.labels == f.labels
        np.testing.assert_allclose(s.boxes, f.boxes, atol=0.5 + 1e-4)  # VOC holds whole pixels
        np.testing.assert_allclose(s.distances, f.distances, atol=1e-3)
        assert s.meta["path_blocked"] == f.path_blocked
        np.testing.assert_array_equal(s.difficult, f.difficult)
        np.testing.assert_array_equal(s.load_image(), f.image)  # PNG is lossless


def test_small_or_mostly_hidden_objects_are_flagged_difficult() -> None:
    cam = CameraModel.default()
    far_small = Obstacle("box", 6.0, 0.0, size=(0.12, 0.12, 0.12))  # ~5 px tall at 6 m
    near = Obstacle("bin", 1.5, 0.6)
    f = render_view(cam, (0.0, 0.0, 0.0), [], [far_small, near], PLAIN)
    flags = dict(zip(f.source_indices.tolist(), f.difficult.tolist()))
    assert flags == {0: True, 1: False}
    h = f.boxes[f.source_indices.tolist().index(0)]
    assert h[3] - h[1] < 8


def test_wall_corner_box_covers_both_walls_next_to_the_corner() -> None:
    cam = CameraModel.default()
    # An inside corner 3 m ahead, slightly left: a far wall meets a left side wall.
    walls = [Wall(3.0, -2.0, 3.0, 0.5), Wall(3.0, 0.5, -1.0, 0.5)]
    f = render_view(cam, (0.0, 0.0, 0.0), walls, [], PLAIN, annotate=["wall_corner"])
    assert f.labels == ["wall_corner"] and f.source_kinds == ["corner"]
    # 20 cm of each wall next to (3, 0.5): the far wall down to y = 0.3, the side wall
    # back to x = 2.8. Their vertical edges run up out of the image, leaning outwards
    # (camera pitched down), so the box's sides are where they cross v = 0.
    us, vs = [], []
    for x, y in ((3.0, 0.3), (3.0, 0.5), (2.8, 0.5)):
        (ub, vb), (ut, vt) = pinhole(np.array([[x, y, 0.0], [x, y, 2.5]]))
        us += [ub, ub + (0.0 - vb) * (ut - ub) / (vt - vb)]
        vs.append(vb)
    np.testing.assert_allclose(f.boxes[0], [min(us), 0.0, max(us), max(vs)], atol=1e-3)
    assert f.distances[0] == pytest.approx(math.hypot(3.0, 0.5), abs=1e-5)
    # A straight run of wall split in two is not a corner; a box in front hides the corner.
    assert len(render_view(cam, (0, 0, 0), [Wall(3, -2, 3, 0), Wall(3, 0, 3, 2)], [], PLAIN,
                           annotate=["wall_corner"])) == 0
    hider = Obstacle("box", 1.5, 0.25, size=(0.3, 0.5, 0.6))
    assert len(render_view(cam, (0, 0, 0), walls, [hider], PLAIN, annotate=["wall_corner"])) == 0
