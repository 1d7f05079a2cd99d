"""Style families of the scene generator: the default look is bit-identical to before
families existed, every family keeps the geometry (boxes, path flags), and each one
changes the image the way it says (flat: few colours; low light: dark and harsh;
degraded: blurred, noisy)."""

from __future__ import annotations

import hashlib
from dataclasses import replace

import cv2
import numpy as np
import pytest

from alpha_n_daemon.detection.camera_model import CameraModel
from alpha_n_daemon.detection.training.synth import (
    Obstacle,
    RenderedFrame,
    SceneStyle,
    SyntheticDataset,
    Wall,
    render_view,
)
from alpha_n_daemon.detection.training.synth_styles import (
    STYLE_FAMILIES,
    apply_style_family,
    style_families,
)

# sha256 of the images (and boxes, labels, path flags) of SyntheticDataset(12, seed=7), and
# of one fixed scene in the default SceneStyle, computed with the generator as it was before
# style families were added (opencv-python 5.1.0, numpy 2.4.6: other builds of OpenCV may
# round a pixel differently, which would change these without anything being wrong).
DATASET_SHA256 = "f7567d97cb4671d3ee7977c91a08a4ed7940b512bacb76fcf6519d0ee8a9fd9d"
FIXED_SCENE_SHA256 = "43655a9360fea83ed4ea9afb550481e59c511bb0cc395a5d32b736422200f7d9"

N = 6  # scenes per family in the comparisons below
SEED = 21


def _dataset_digest(ds: SyntheticDataset) -> str:
    h = hashlib.sha256()
    for i in range(len(ds)):
        f = ds.frame(i)
        h.update(f.image.tobytes())
        h.update(np.ascontiguousarray(f.boxes, np.float32).tobytes())
        h.update(repr((f.labels, f.path_blocked)).encode())
    return h.hexdigest()


@pytest.fixture(scope="module")
def frames() -> dict[str, list[RenderedFrame]]:
    """The same N layouts in every family."""
    return {fam: [SyntheticDataset(N, SEED, style=fam).frame(i) for i in range(N)]
            for fam in STYLE_FAMILIES}


def _grey(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float64)


def _colours(pixels: np.ndarray) -> int:
    """Distinct BGR colours among the pixels."""
    p = pixels.reshape(-1, 3).astype(np.int32)
    return len(np.unique(p[:, 0] << 16 | p[:, 1] << 8 | p[:, 2]))


def _laplacian_var(img: np.ndarray) -> float:
    return float(cv2.Laplacian(_grey(img), cv2.CV_64F).var())


# ----------------------------------------------------------------------------- default


def test_default_style_is_bit_identical_to_before_families() -> None:
    assert _dataset_digest(SyntheticDataset(12, 7)) == DATASET_SHA256
    assert _dataset_digest(SyntheticDataset(12, 7, style="textured")) == DATASET_SHA256
    cam = CameraModel.default()
    walls = [Wall(-1, 1.2, 8, 1.2), Wall(-1, -1.2, 8, -1.2)]
    obs = [Obstacle("person_legs", 1.5, 0.2, yaw=1.0), Obstacle("box", 2.5, -0.5)]
    image = render_view(cam, (0.0, 0.0, 0.0), walls, obs).image
    assert hashlib.sha256(image.tobytes()).hexdigest() == FIXED_SCENE_SHA256


def test_textured_family_leaves_the_scene_alone() -> None:
    rng = np.random.default_rng(0)
    walls, obs, style = [Wall(0, 1, 5, 1)], [Obstacle("box", 2.0, 0.0)], SceneStyle()
    state = rng.bit_generator.state
    assert apply_style_family("textured", rng, walls, obs, style) == (walls, obs, style)
    assert rng.bit_generator.state == state  # draws nothing


def test_families_keep_the_geometry(frames: dict[str, list[RenderedFrame]]) -> None:
    for fam in STYLE_FAMILIES:
        for ref, got in zip(frames["textured"], frames[fam]):
            np.testing.assert_array_equal(got.boxes, ref.boxes)
            assert got.labels == ref.labels and got.path_blocked == ref.path_blocked
            np.testing.assert_array_equal(got.instance_mask, ref.instance_mask)
        assert any(not np.array_equal(a.image, b.image)
                   for a, b in zip(frames["textured"], frames[fam])) or fam == "textured"


# ----------------------------------------------------------------------------- the looks


def test_flat_has_few_colours_and_an_untextured_floor(
        frames: dict[str, list[RenderedFrame]]) -> None:
    cam = CameraModel.default()
    floor_rows = slice(int(cam.horizon_v) + 10, cam.height)  # well below the horizon
    for tex, flat in zip(frames["textured"], frames["flat"]):
        assert _colours(flat.image) < 0.05 * _colours(tex.image)
        floor = flat.instance_mask[floor_rows] == 0
        if floor.sum() > 500:
            # one flat colour (a few more where the far-floor haze rounds differently)
            assert _colours(flat.image[floor_rows][floor]) <= 10
            assert _colours(tex.image[floor_rows][floor]) > 50
    # saturated: the flat images' mean HSV saturation is well above the textured ones'
    sat = {fam: np.mean([cv2.cvtColor(f.image, cv2.COLOR_BGR2HSV)[..., 1].mean()
                         for f in frames[fam]]) for fam in ("textured", "flat")}
    assert sat["flat"] > 2.0 * sat["textured"]


def test_low_light_is_dark_with_strong_contrast(
        frames: dict[str, list[RenderedFrame]]) -> None:
    for tex, dark in zip(frames["textured"], frames["low_light"]):
        g_tex, g_dark = _grey(tex.image), _grey(dark.image)
        assert g_dark.mean() < 0.45 * g_tex.mean()
        # relative contrast (std / mean) goes up, not just the brightness down
        assert g_dark.std() / g_dark.mean() > 1.3 * g_tex.std() / g_tex.mean()


def _render(ds: SyntheticDataset, i: int, style: SceneStyle) -> np.ndarray:
    """Sample i's scene in another style (same noise stream for every style)."""
    pose, walls, obstacles, _ = ds.scene(i)
    return render_view(ds.camera, pose, walls, obstacles, style, np.random.default_rng(i)).image


def test_degraded_blurs_and_adds_noise() -> None:
    ds = SyntheticDataset(N, SEED, style="degraded")
    ratios, noise = [], []
    for i in range(N):
        style = ds.scene(i)[3]
        assert style.motion_blur_px >= 7 and style.noise_sigma >= 10
        assert style.jpeg_quality is not None and style.jpeg_quality <= 30
        sharp = _render(ds, i, replace(style, motion_blur_px=0.0, noise_sigma=0.0,
                                       jpeg_quality=None))
        blurred = _render(ds, i, replace(style, noise_sigma=0.0, jpeg_quality=None))
        noisy = _render(ds, i, replace(style, jpeg_quality=None))
        ratios.append(_laplacian_var(blurred) / _laplacian_var(sharp))
        noise.append(float(np.std(noisy.astype(float) - blurred.astype(float))))
        full = ds.frame(i).image
        assert np.abs(full.astype(float) - noisy.astype(float)).mean() > 0.5  # JPEG too
    assert max(ratios) < 0.5 and np.median(ratios) < 0.3  # blur removes the fine detail
    assert min(noise) > 5.0  # grey levels of added sensor noise (after clipping)


# ----------------------------------------------------------------------------- plumbing


def test_style_names_and_cycling() -> None:
    assert style_families("flat, low_light,flat") == ("flat", "low_light")
    with pytest.raises(ValueError, match="unknown style family 'sepia'"):
        style_families("textured,sepia")
    with pytest.raises(ValueError, match="unknown style family"):
        SyntheticDataset(2, 0, style="plain")  # type: ignore[arg-type]
    ds = SyntheticDataset(4, 3, style=("textured", "flat"))
    assert [ds.style_of(i) for i in range(4)] == ["textured", "flat", "textured", "flat"]
    assert [ds[i].meta["style"] for i in range(2)] == ["textured", "flat"]
    # sample 0 of the mixed set is sample 0 of the textured set
    np.testing.assert_array_equal(ds[0].image, SyntheticDataset(4, 3)[0].image)
    with pytest.raises(ValueError, match="gamma"):
        SceneStyle(gamma=0.0)


def test_camera_jitter_draws_each_scenes_mounting_within_its_ranges() -> None:
    from alpha_n_daemon.detection.training.synth import CameraJitter

    plain = SyntheticDataset(6, 3)
    jittered = SyntheticDataset(6, 3, camera_jitter=CameraJitter())
    again = SyntheticDataset(6, 3, camera_jitter=CameraJitter())
    heights, pitches = set(), set()
    for i in range(6):
        assert plain.camera_of(i) is plain.camera  # no jitter: the dataset's camera
        cam = jittered.camera_of(i)
        c = cam.config
        assert 0.10 <= c.height_m <= 0.35 and 0.0 <= c.pitch_deg <= 15.0
        assert (cam.width, cam.height) == (plain.camera.width, plain.camera.height)
        assert again.camera_of(i).config == c  # a function of (seed, i)
        heights.add(round(c.height_m, 4))
        pitches.add(round(c.pitch_deg, 4))
    assert len(heights) == len(pitches) == 6
    # rendered with that camera: the horizon moves with the pitch, the boxes with it
    a, b = plain.frame(0), jittered.frame(0)
    assert a.image.shape == b.image.shape and not np.array_equal(a.image, b.image)
    s = jittered[0]
    assert s.boxes.shape[1] == 4 and (s.boxes[:, 2] <= plain.camera.width + 1e-6).all()
