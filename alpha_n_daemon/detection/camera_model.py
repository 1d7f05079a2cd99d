"""Pinhole model of the robot's forward camera (Pi camera v2), ~20 cm above the floor.

Used twice: the synthetic renderer projects the world through it, and the live obstacle
pipeline inverts it (a detection box's bottom edge touches the floor, so the ray through
that pixel meets the floor plane at the obstacle's distance and bearing).

Conventions (all right-handed, metres, radians):

- World: a 2-D floor plane, x east, y north, z up. A robot pose is `(x, y, heading)`, the
  heading measured counter-clockwise from +x (so 0 = east, pi/2 = north).
- Robot frame: x forward, y left, z up, origin on the floor under the robot's reference point.
  A bearing is the angle from robot +x towards +y: positive to the LEFT (counter-clockwise).
- Camera: at `(forward_offset_m, 0, height_m)` in the robot frame, looking forward and tilted
  DOWN by `pitch_deg` (no roll, no yaw). Camera axes follow OpenCV: X right, Y down, Z forward.
- Pixels: continuous coordinates, `u` to the right, `v` down, with the image covering
  `[0, image_width] x [0, image_height]`; pixel (i, j) is the unit square whose centre is
  `(i + 0.5, j + 0.5)`. The principal point is the image centre; pixels are square, so
  `fy = fx = (image_width / 2) / tan(hfov / 2)`.

Defaults are the Pi camera v2 (62.2 x 48.8 degree field of view) at 320 x 240.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from pydantic import Field

from alpha_n_daemon.config_base import StrictModel


class CameraConfig(StrictModel):
    """Mounting and optics of the forward camera (the `[camera]`-style section's geometry)."""

    height_m: float = Field(0.20, gt=0.0, le=3.0, description="lens height above the floor")
    pitch_deg: float = Field(
        5.0, ge=-60.0, le=80.0, description="down-tilt of the optical axis (positive: down)"
    )
    hfov_deg: float = Field(
        62.2, gt=5.0, lt=170.0, description="horizontal field of view (Pi camera v2: 62.2)"
    )
    image_width: int = Field(320, ge=8, le=8192)
    image_height: int = Field(240, ge=8, le=8192)
    forward_offset_m: float = Field(
        0.0,
        ge=-2.0,
        le=2.0,
        description="lens position ahead of the robot's reference point (distances and "
        "bearings are reported from the reference point)",
    )
    # 0.4: about the obstacle classes' mean footprint depth (0.33-0.5 m, tables more);
    # on renderer boxes 0 m agrees with the renderer's path flag on 96.6% of images, 0.3 m
    # on 99.5%, 0.4 m and more on 99.7% (seeds 0 and 2, 600 images)
    obstacle_depth_m: float = Field(
        0.4,
        ge=0.0,
        le=5.0,
        description="assumed depth of an obstacle behind its near edge: a box's side edges "
        "are the silhouette of its far corners, so the floor under them lies this much "
        "further ahead than the bottom edge (0: take them at the bottom edge's distance)",
    )


class Pose2D(NamedTuple):
    """Robot pose on the floor plane: position (m) and heading (rad, CCW from world +x)."""

    x: float
    y: float
    heading: float


class CameraModel:
    """Projection between the robot/world frames and pixels, for one `CameraConfig`.

    Cheap to build; holds only a few precomputed matrices. Thread-safe (immutable).
    """

    def __init__(self, config: CameraConfig | None = None) -> None:
        self.config = config if config is not None else CameraConfig()
        c = self.config
        self.width = c.image_width
        self.height = c.image_height
        self.fx = (c.image_width / 2.0) / math.tan(math.radians(c.hfov_deg) / 2.0)
        self.fy = self.fx
        self.cx = c.image_width / 2.0
        self.cy = c.image_height / 2.0
        self.K = np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )
        th = math.radians(c.pitch_deg)
        s, co = math.sin(th), math.cos(th)
        # Rows: the camera's X (right), Y (down), Z (optical axis) expressed in the robot
        # frame; p_cam = R (p_robot - C). Tilting down turns Z towards -z and Y backwards.
        self.R_cam_robot = np.array(
            [[0.0, -1.0, 0.0], [-s, 0.0, -co], [co, 0.0, -s]], dtype=np.float64
        )
        self.centre_robot = np.array([c.forward_offset_m, 0.0, c.height_m], dtype=np.float64)
        self._pitch = th

    # ------------------------------------------------------------------ derived facts

    @classmethod
    def default(cls) -> CameraModel:
        """The Pi camera v2 at 20 cm, 5 degrees down, 320 x 240."""
        return cls(CameraConfig())

    def with_image_size(self, width: int, height: int) -> CameraModel:
        """Same mounting and horizontal field of view at another resolution."""
        return CameraModel(
            self.config.model_copy(update={"image_width": width, "image_height": height})
        )

    @property
    def vfov_deg(self) -> float:
        """Vertical field of view implied by the square pixels."""
        return math.degrees(2.0 * math.atan(self.cy / self.fy))

    @property
    def horizon_v(self) -> float:
        """Image row (continuous v) of the horizon: rays there are horizontal. Floor pixels
        have v > horizon_v. Above the image top (negative) when the camera looks far down."""
        return self.cy - self.fy * math.tan(self._pitch)

    # ------------------------------------------------------------------ forward: 3-D -> pixel

    def robot_to_camera(self, points_robot: np.ndarray) -> np.ndarray:
        """(N, 3) robot-frame points -> (N, 3) camera-frame points (X right, Y down, Z fwd)."""
        p = np.asarray(points_robot, dtype=np.float64).reshape(-1, 3)
        return (p - self.centre_robot) @ self.R_cam_robot.T

    def project_robot(self, points_robot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project (N, 3) robot-frame points. Returns (uv (N, 2), depth (N,)), depth being
        the camera Z; points with depth <= 0 (behind the lens) get uv = NaN."""
        pc = self.robot_to_camera(points_robot)
        z = pc[:, 2]
        uv = np.full((pc.shape[0], 2), np.nan, dtype=np.float64)
        ok = z > 1e-12
        uv[ok, 0] = self.fx * pc[ok, 0] / z[ok] + self.cx
        uv[ok, 1] = self.fy * pc[ok, 1] / z[ok] + self.cy
        return uv, z

    def project_point(self, x: float, y: float, z: float) -> tuple[float, float] | None:
        """One robot-frame point -> (u, v), or None when it is behind the lens. The result
        may lie outside the image."""
        uv, depth = self.project_robot(np.array([[x, y, z]]))
        if depth[0] <= 1e-12:
            return None
        return float(uv[0, 0]), float(uv[0, 1])

    def world_extrinsics(self, pose: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """(R, t) with p_cam = R @ p_world + t for a robot at `pose` = (x, y, heading)."""
        px, py, heading = float(pose[0]), float(pose[1]), float(pose[2])
        ch, sh = math.cos(heading), math.sin(heading)
        # Robot frame from world: rotate by -heading about z after moving the origin.
        r_robot_world = np.array([[ch, sh, 0.0], [-sh, ch, 0.0], [0.0, 0.0, 1.0]])
        t_robot_world = -r_robot_world @ np.array([px, py, 0.0])
        r = self.R_cam_robot @ r_robot_world
        t = self.R_cam_robot @ (t_robot_world - self.centre_robot)
        return r, t

    def camera_position_world(self, pose: Sequence[float]) -> np.ndarray:
        """Lens position (3,) in world coordinates for a robot at `pose`."""
        px, py, heading = float(pose[0]), float(pose[1]), float(pose[2])
        f = self.config.forward_offset_m
        return np.array(
            [px + f * math.cos(heading), py + f * math.sin(heading), self.config.height_m]
        )

    def floor_homography(self, pose: Sequence[float]) -> np.ndarray:
        """3x3 H mapping homogeneous world floor points (x, y, 1) to homogeneous pixels,
        valid for floor points in front of the lens."""
        r, t = self.world_extrinsics(pose)
        return self.K @ np.column_stack([r[:, 0], r[:, 1], t])

    # ------------------------------------------------------------------ inverse: pixel -> ray

    def pixel_ray_robot(self, u: float, v: float) -> np.ndarray:
        """Unit direction (3,) in the robot frame of the ray through pixel (u, v)."""
        d_cam = np.array([(u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0])
        d = self.R_cam_robot.T @ d_cam
        return d / np.linalg.norm(d)

    def bearing_of_pixel(self, u: float, v: float) -> float:
        """Bearing (rad, positive left) of the vertical plane containing the ray (u, v)."""
        d = self.pixel_ray_robot(u, v)
        return math.atan2(d[1], d[0])

    def bearing_of_column(self, u: float) -> float:
        """Bearing (rad, positive left) of image column `u` at the horizon row.

        With the camera pitched, a column is not exactly one bearing: lower rows (near floor)
        fan out by a factor 1/(cos(pitch) - tan(row angle) sin(pitch)), about 4% at the image
        bottom for 5 degrees. Use `ground_point_from_pixel` where the row is known.
        """
        return math.atan(-(u - self.cx) * math.cos(self._pitch) / self.fx)

    def ground_point_from_pixel(self, u: float, v: float) -> tuple[float, float] | None:
        """Where the ray through pixel (u, v) meets the floor, as (distance_m, bearing_rad)
        from the robot's reference point (bearing positive to the left), or None when the
        ray does not go down (at or above the horizon).

        No range cap: rows just below the horizon give very large distances, and the caller
        decides what range it trusts."""
        d = self.pixel_ray_robot(u, v)
        if d[2] >= -1e-9:
            return None
        t = -self.config.height_m / d[2]
        gx = self.centre_robot[0] + t * d[0]
        gy = t * d[1]
        return math.hypot(gx, gy), math.atan2(gy, gx)

    def lateral_behind(self, forward_m: np.ndarray, lateral_m: np.ndarray,
                       depth_m: float) -> np.ndarray:
        """Lateral offsets of the lens rays through floor points (robot frame: forward,
        lateral) where they are `depth_m` further ahead. A box's side edges are where its
        far corners show, so the floor under the bottom edge's ends puts an obstacle's
        side nearer the centre line than it is; this is where a `depth_m` deep one has it.
        """
        along = np.maximum(np.asarray(forward_m, np.float64) - self.config.forward_offset_m,
                           1e-6)
        return np.asarray(lateral_m, np.float64) * (along + depth_m) / along

    def ground_points_from_pixels(
        self, u: np.ndarray, v: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised `ground_point_from_pixel`: arrays of (distance, bearing), NaN where the
        ray does not reach the floor."""
        uu = np.asarray(u, dtype=np.float64)
        vv = np.asarray(v, dtype=np.float64)
        d_cam = np.stack(
            np.broadcast_arrays((uu - self.cx) / self.fx, (vv - self.cy) / self.fy, 1.0), -1
        )
        d = d_cam @ self.R_cam_robot  # row-vector form of R^T @ d
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(d[..., 2] < -1e-9, -self.config.height_m / d[..., 2], np.nan)
        gx = self.centre_robot[0] + t * d[..., 0]
        gy = t * d[..., 1]
        return np.hypot(gx, gy), np.arctan2(gy, gx)

    def forward_distance_of_row(self, v: float) -> float | None:
        """Forward (robot x) distance of the floor seen at row `v` from the lens; with no
        roll every pixel of a row sees the floor at the same forward distance. None above
        the horizon."""
        b = (v - self.cy) / self.fy
        down = b * math.cos(self._pitch) + math.sin(self._pitch)
        if down <= 1e-9:
            return None
        return self.config.height_m * (math.cos(self._pitch) - b * math.sin(self._pitch)) / down
