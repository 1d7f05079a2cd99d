"""The `[camera]` config section: the camera's geometry plus where its frames come from.

The geometry (height, pitch, field of view, image size, lens offset) is the detection
package's `CameraConfig`, shared with the synthetic renderer, so training images and the live
pipeline use one camera model. This section adds what only the daemon needs: the OpenCV
source, how long to wait for frames, the reconnect back-off, which detected classes are not
obstacles, and which detector a simulated mission runs.

Example:

    [camera]
    source = "/dev/video0"    # or 0, "clip.avi", "libcamerasrc ! ... ! appsink"
    height_m = 0.20
    pitch_deg = 5.0
    not_obstacles = ["door", "wall_corner"]
    free_space = "either"     # the free-space check: "off", "either", "both", "only"
"""

from __future__ import annotations

from typing import Literal, get_args

from pydantic import Field, field_validator, model_validator

from alpha_n_daemon.detection.camera_model import CameraConfig

#: Classes the detector knows that are part of the building, not in the robot's way: a door
#: in a corridor's side wall or the corner at a junction must not stop the robot.
DEFAULT_NOT_OBSTACLES: tuple[str, ...] = ("door", "wall_corner")
#: `[camera] free_space`: how the class-agnostic free-space check's verdict joins the
#: detector's (perception.path_assessment; docs/free-space.md)
FreeSpaceMode = Literal["off", "either", "both", "only"]
FREE_SPACE_MODES: tuple[FreeSpaceMode, ...] = get_args(FreeSpaceMode)
#: the largest OpenCV device index (V4L2 numbers its devices /dev/video0..)
MAX_DEVICE_INDEX = 255


class CameraSection(CameraConfig):
    """`[camera]`: geometry (from CameraConfig) + source, timing and obstacle classes."""

    #: an OpenCV source: a device index (0), a V4L2 device path ("/dev/video0"), a video
    #: file, or a GStreamer pipeline (any string containing "!", needs OpenCV with GStreamer)
    source: int | str = 0
    #: the VideoCapture backend; "auto" picks V4L2 for /dev/video*, GStreamer for pipelines
    capture_api: Literal["auto", "v4l2", "gstreamer", "ffmpeg", "any"] = "auto"
    #: frame rate asked of the device (None: the device's default); video files play at
    #: their own recorded rate, so a recorded run replays as it was filmed
    fps: float | None = Field(default=None, gt=0, le=240)
    #: a camera that delivers no new frame for this long has failed (unplugged, hung)
    read_timeout_s: float = Field(default=1.0, gt=0, le=60)
    #: the first frame after (re)opening may take this long (sensor start-up, auto exposure)
    first_frame_timeout_s: float = Field(default=5.0, gt=0, le=120)
    #: after a failure, retry after this long, doubling per failure up to reconnect_max_s
    reconnect_initial_s: float = Field(default=0.25, gt=0, le=60)
    reconnect_max_s: float = Field(default=8.0, gt=0, le=600)
    #: the camera task's period on the robot: at most one frame per period goes to the
    #: detector (in simulation: `[simulation] camera_period_s`)
    period_s: float = Field(default=0.1, gt=0, le=5)
    #: detected classes that never block the path (names from `[detector] classes`)
    not_obstacles: tuple[str, ...] = DEFAULT_NOT_OBSTACLES
    #: detections whose ground distance is beyond this are dropped (too far to trust: the
    #: distance error grows with the square of the distance near the horizon)
    max_range_m: float = Field(default=4.0, gt=0, le=50)
    #: the detector of a simulated mission: "ground_truth" reads the simulated world (fast,
    #: the default for tests and missions); "model" runs `[detector]`'s Faster R-CNN on
    #: frames rendered from the simulated world by the training-data renderer
    sim_detector: Literal["ground_truth", "model"] = "ground_truth"
    #: the class-agnostic free-space check (where the floor ahead stops, whatever stops
    #: it) and how it joins the detector: "off" (detector alone), "either" (blocked when
    #: either says so), "both" (the detector's in-path sightings count only where the
    #: floor stops), "only" (the free-space check decides); docs/free-space.md. It runs on
    #: real frames: the robot's camera, or `sim_detector = "model"`'s rendered ones
    free_space: FreeSpaceMode = "either"
    #: how far ahead of the lens the free-space check looks; the map's walls ahead are
    #: left out (it looks up to `free_space_wall_margin_m` short of them)
    free_space_range_m: float = Field(default=3.0, ge=0.5, le=10)
    free_space_wall_margin_m: float = Field(default=0.3, ge=0, le=2)

    @field_validator("source", mode="before")
    @classmethod
    def _index_or_text(cls, value: object) -> object:
        # one message for the two kinds a source may be (not one per kind)
        if isinstance(value, bool) or not isinstance(value, (int, str)):
            raise ValueError("must be a device index (an integer) or a string (a device path, "
                             "a video file or a GStreamer pipeline)")
        return value

    @field_validator("source")
    @classmethod
    def _usable_source(cls, value: int | str) -> int | str:
        if isinstance(value, int):
            if not 0 <= value <= MAX_DEVICE_INDEX:
                raise ValueError(f"a device index must be >= 0 and <= {MAX_DEVICE_INDEX}")
            return value
        if not value.strip():
            raise ValueError("must name a device index, a device path, a file or a pipeline")
        return value

    @field_validator("not_obstacles")
    @classmethod
    def _no_blank_names(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        if any(not name.strip() for name in value):
            raise ValueError("class names must not be empty")
        return value

    @model_validator(mode="after")
    def _backoff_order(self) -> CameraSection:
        if self.reconnect_max_s < self.reconnect_initial_s:
            raise ValueError(
                f"camera: reconnect_max_s ({self.reconnect_max_s:g}) must be at least "
                f"reconnect_initial_s ({self.reconnect_initial_s:g})")
        return self

    def geometry(self) -> CameraConfig:
        """The plain camera geometry (for CameraModel and the renderer's caches)."""
        return CameraConfig(**{name: getattr(self, name) for name in CameraConfig.model_fields})
