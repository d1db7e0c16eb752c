"""Pinhole camera with radial distortion, mounted on a train above the rail-top plane.

World frame (shared by all of `core.geometry` and `core.world`): X right, Y forward, Z up, metres;
the rail-top plane is Z = 0 and the camera centre is at (0, 0, height_m).

Image frame: x = column, y = row, in pixels, with pixel centres at integer coordinates (OpenCV
convention), so pixel (row i, column j) covers [j - 0.5, j + 0.5) x [i - 0.5, i + 0.5). The default
principal point is the frame centre ((width - 1) / 2, (height - 1) / 2).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

# Points closer than this along the optical axis are treated as behind the camera: projecting them
# would blow up and they are never visible in a real frame anyway.
MIN_DEPTH_M = 0.05


def _rotation_camera_to_world(pitch_deg: float, yaw_deg: float, roll_deg: float) -> np.ndarray:
    """(3, 3) matrix: columns are the camera axes (x right, y down, z forward) in world axes."""
    pitch, yaw, roll = (math.radians(a) for a in (pitch_deg, yaw_deg, roll_deg))
    # Level camera looking along +Y: x_cam = X, y_cam = -Z, z_cam = Y.
    base = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    # Pitch: positive tilts the optical axis down (rotation about world X by -pitch).
    cp, sp = math.cos(-pitch), math.sin(-pitch)
    rot_x = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
    # Yaw: positive turns the optical axis to the right (+X), a rotation about world Z by -yaw.
    cy, sy = math.cos(-yaw), math.sin(-yaw)
    rot_z = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    # Roll: rotation about the optical axis; positive turns the camera clockwise seen from behind,
    # so the scene appears turned anticlockwise in the image.
    cr, sr = math.cos(roll), math.sin(roll)
    rot_roll = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
    return rot_z @ rot_x @ base @ rot_roll


@dataclass(frozen=True, slots=True)
class Camera:
    """Pinhole camera: intrinsics, OpenCV radial distortion (k1, k2) and a pose above the rails.

    Attributes:
        width, height: frame size in px.
        fx, fy: focal lengths in px.
        cx, cy: principal point in px; None means the frame centre ((width - 1) / 2, ...).
        k1, k2: radial distortion, x_d = x (1 + k1 r^2 + k2 r^4) on normalised coordinates.
        height_m: camera centre height above the rail-top plane Z = 0, metres.
        pitch_deg: optical axis below the horizontal (positive looks down), degrees.
        yaw_deg: optical axis to the right of +Y (positive looks right), degrees.
        roll_deg: rotation about the optical axis, degrees.
    """

    width: int = 1920
    height: int = 1080
    fx: float = 1900.0
    fy: float = 1900.0
    cx: float | None = None
    cy: float | None = None
    k1: float = 0.0
    k2: float = 0.0
    height_m: float = 2.6
    pitch_deg: float = 4.0
    yaw_deg: float = 0.0
    roll_deg: float = 0.0

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise ValueError(f"camera size must be positive, got {self.width}x{self.height}")
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"focal lengths must be > 0 px, got fx={self.fx}, fy={self.fy}")
        if not self.height_m > 0:
            raise ValueError(f"height_m must be > 0 (camera above the rails), got {self.height_m}")
        if not -60.0 < self.pitch_deg < 80.0:
            raise ValueError(f"pitch_deg must lie in (-60, 80), got {self.pitch_deg}")

    @property
    def principal_point(self) -> tuple[float, float]:
        cx = (self.width - 1) / 2.0 if self.cx is None else float(self.cx)
        cy = (self.height - 1) / 2.0 if self.cy is None else float(self.cy)
        return cx, cy

    @property
    def centre_world(self) -> np.ndarray:
        """(3,) camera centre in world metres."""
        return np.array([0.0, 0.0, self.height_m])

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) world -> camera rotation R, so p_cam = R (p_world - centre)."""
        return _rotation_camera_to_world(self.pitch_deg, self.yaw_deg, self.roll_deg).T

    def project(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points into the image.

        Args:
            points_world: (N, 3) float, metres.

        Returns:
            uv: (N, 2) float64 pixel coordinates (x, y); NaN where the point is behind the camera
                (depth < MIN_DEPTH_M).
            depth: (N,) float64 distance along the optical axis in metres (may be <= 0 for points
                behind the camera).
        """
        points = np.asarray(points_world, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points_world must have shape (N, 3), got {points.shape}")
        cam = (points - self.centre_world) @ self.rotation.T  # (N, 3)
        depth = cam[:, 2]
        in_front = depth >= MIN_DEPTH_M
        safe = np.where(in_front, depth, 1.0)
        x, y = cam[:, 0] / safe, cam[:, 1] / safe
        x, y = self.distort(x, y)
        cx, cy = self.principal_point
        uv = np.stack([self.fx * x + cx, self.fy * y + cy], axis=1)
        uv[~in_front] = np.nan
        return uv, depth

    def distort(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply radial distortion to normalised coordinates (same shapes in and out)."""
        if self.k1 == 0.0 and self.k2 == 0.0:
            return x, y
        r2 = x * x + y * y
        factor = 1.0 + self.k1 * r2 + self.k2 * r2 * r2
        return x * factor, y * factor

    def undistort(self, xd: np.ndarray, yd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Invert `distort` by fixed-point iteration (at most 8 steps, stops below 1e-9 change)."""
        if self.k1 == 0.0 and self.k2 == 0.0:
            return xd, yd
        x, y = xd, yd
        for _ in range(8):
            r2 = x * x + y * y
            factor = 1.0 + self.k1 * r2 + self.k2 * r2 * r2
            x_next, y_next = xd / factor, yd / factor
            change = np.max(np.abs(x_next - x) + np.abs(y_next - y), initial=0.0)
            x, y = x_next, y_next
            if change < 1e-9:
                break
        return x, y

    def rays(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """World-frame (unnormalised) ray directions through pixels (u, v); shape (..., 3)."""
        u = np.asarray(u, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        cx, cy = self.principal_point
        x, y = self.undistort((u - cx) / self.fx, (v - cy) / self.fy)
        cam_to_world = self.rotation.T
        return (
            x[..., None] * cam_to_world[:, 0]
            + y[..., None] * cam_to_world[:, 1]
            + np.ones_like(x)[..., None] * cam_to_world[:, 2]
        )

    def ground_points(
        self, u: np.ndarray, v: np.ndarray, z: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Intersect the rays through pixels (u, v) with the horizontal plane Z = z.

        Distortion is inverted by fixed-point iteration (see `undistort`), so the result is exact
        up to that iteration's tolerance.

        Args:
            u: pixel columns, any shape (...).
            v: pixel rows, same shape as u.
            z: plane height in metres (0 = rail top); must be below the camera.

        Returns:
            points: (..., 3) float64 world points; NaN where the ray misses the plane.
            valid: (...) bool, True where the ray hits the plane in front of the camera.
        """
        if not z < self.height_m:
            raise ValueError(f"plane z={z} must lie below the camera (height_m={self.height_m})")
        direction = self.rays(u, v)
        dz = direction[..., 2]
        valid = dz < -1e-12
        t = np.where(valid, (z - self.height_m) / np.where(valid, dz, -1.0), np.nan)
        points = self.centre_world + t[..., None] * direction
        return points, valid

    def horizon_row(self, x: float | None = None) -> float:
        """Image row of the horizon (rays parallel to the ground) at column x (default centre)."""
        cx, cy = self.principal_point
        x = cx if x is None else x
        # The horizon is where the camera-frame ray has zero world-Z component.
        r = self.rotation.T  # camera -> world
        xn = (x - cx) / self.fx
        # r[2,0] xn + r[2,1] yn + r[2,2] = 0 (distortion ignored: used only for layout).
        if abs(r[2, 1]) < 1e-12:
            return float("nan")
        yn = -(r[2, 0] * xn + r[2, 2]) / r[2, 1]
        return float(self.fy * yn + cy)

    def to_json(self) -> dict:
        """Plain-JSON dict of every field."""
        return asdict(self)

    @classmethod
    def from_json(cls, record: dict) -> Camera:
        """Rebuild from `to_json` output; unknown keys are an error."""
        names = {f.name for f in fields(cls)}
        unknown = set(record) - names
        if unknown:
            raise ValueError(f"unknown camera keys {sorted(unknown)}; allowed: {sorted(names)}")
        return cls(**record)
