"""Frame conventions and camera / tile geometry: the one module that converts angles and axes.

Every other module imports these helpers instead of converting on its own (design notes, section 3).
This module is a leaf: it imports numpy only.

Frames
------
* World W: x east, y north, z up, metres; origin = the road network's local origin.
* Yaw psi: radians, counter-clockwise from +x (east). SUMO's angle alpha is degrees clockwise from
  north, so ``psi = radians(90 - alpha)``. highway-env draws with screen y down: its (x, y) maps to
  world (x, -y) and its heading h to ``psi = -h``.
* Vehicle V: x forward, y left, z up. The ego *pose* is that of the vehicle's geometric centre
  (SUMO reports the front-bumper centre; :func:`centre_from_front_bumper` converts, once).
* Camera C (OpenCV): x right, y down, z forward, mounted on V at ``CameraMount`` (forward / left
  offset, height above ground, pitch, roll). Pitch > 0 tilts the optical axis up; roll > 0 rotates
  the camera about its optical axis from +x towards +y (the image content turns counter-clockwise).
* Pixels: u right, v down; pixel (0, 0) is the centre of the top-left pixel.
* Satellite tile: orthographic, u east / v south when ``rotation_rad == 0`` (north-up); the tile
  centre (``(w-1)/2, (h-1)/2`` in pixels) is the world point it was requested at. A rotated tile has
  its u axis along world direction ``rotation_rad`` (counter-clockwise from east).
* Errors in the ground-truth vehicle frame: ``e = R(-psi_gt) (p_est - p_gt)``; longitudinal = e_x,
  lateral = e_y (positive = estimate left of the truth); heading = wrap(psi_est - psi_gt).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# ----------------------------------------------------------------------------------------------
# Angles and planar rotations


def wrap_pi(angle_rad):
    """Wrap angles [rad] into (-pi, pi]."""
    a = np.asarray(angle_rad, dtype=float)
    w = np.mod(a + np.pi, 2.0 * np.pi) - np.pi  # [-pi, pi)
    w = np.where(w <= -np.pi, w + 2.0 * np.pi, w)
    return float(w) if w.ndim == 0 else w


def wrap_deg(angle_deg):
    """Wrap angles [deg] into (-180, 180]."""
    return np.degrees(wrap_pi(np.radians(angle_deg)))


def yaw_from_sumo_angle(angle_deg):
    """SUMO angle [deg, clockwise from north] -> yaw [rad, counter-clockwise from east]."""
    return wrap_pi(np.radians(90.0 - np.asarray(angle_deg, dtype=float)))


def sumo_angle_from_yaw(yaw_rad):
    """Yaw [rad, CCW from east] -> SUMO angle [deg, clockwise from north] in [0, 360)."""
    return np.mod(90.0 - np.degrees(np.asarray(yaw_rad, dtype=float)), 360.0)


def xy_world_from_highway_env(xy_hw):
    """highway-env position (x right, y down on screen) [m] -> world xy [m]."""
    xy = np.array(xy_hw, dtype=float)
    xy[..., 1] *= -1.0
    return xy


def yaw_from_highway_env(heading_rad):
    """highway-env heading (from +x, screen y down) -> world yaw [rad]."""
    return wrap_pi(-np.asarray(heading_rad, dtype=float))


def rot2(yaw_rad: float) -> np.ndarray:
    """2x2 rotation by ``yaw_rad`` (counter-clockwise)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s], [s, c]])


def heading_vector(yaw_rad):
    """Unit vector(s) [..., 2] pointing along yaw."""
    yaw = np.asarray(yaw_rad, dtype=float)
    return np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)


def centre_from_front_bumper(xy_front, yaw_rad, length_m):
    """SUMO front-bumper position -> geometric centre of a vehicle of ``length_m``."""
    return np.asarray(xy_front, dtype=float) - 0.5 * length_m * heading_vector(yaw_rad)


def front_bumper_from_centre(xy_centre, yaw_rad, length_m):
    """Geometric centre -> SUMO front-bumper position (for ``moveToXY``)."""
    return np.asarray(xy_centre, dtype=float) + 0.5 * length_m * heading_vector(yaw_rad)


def pose_errors(xy_est, yaw_est, xy_gt, yaw_gt):
    """Errors of an estimate in the ground-truth vehicle frame.

    Args: positions [..., 2] in metres, yaws in radians (broadcastable).
    Returns: ``(longitudinal_m, lateral_m, heading_deg)``; longitudinal along the true heading,
    lateral positive when the estimate lies to the left of the truth, heading wrapped to (-180, 180].
    """
    d = np.asarray(xy_est, dtype=float) - np.asarray(xy_gt, dtype=float)
    yaw_gt = np.asarray(yaw_gt, dtype=float)
    c, s = np.cos(yaw_gt), np.sin(yaw_gt)
    lon = c * d[..., 0] + s * d[..., 1]
    lat = -s * d[..., 0] + c * d[..., 1]
    head = wrap_deg(np.degrees(np.asarray(yaw_est, dtype=float) - yaw_gt))
    return lon, lat, head


# ----------------------------------------------------------------------------------------------
# Camera


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics [px]. ``cx, cy`` are in the pixel-centre convention of this module."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def kitti_like(cls, width: int = 512, height: int = 128) -> "Intrinsics":
        """Square pixels with KITTI's horizontal field of view (81.4 deg), principal point centred.

        The default 128x512 is a quarter of the paper's 256x1024 pixel count; ``paper()`` gives that.
        """
        hfov = 2.0 * math.atan(621.0 / 721.5)  # KITTI cam2: 1242 px wide, fx = 721.5 px
        f = (width / 2.0) / math.tan(hfov / 2.0)
        return cls(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)

    @classmethod
    def paper(cls) -> "Intrinsics":
        return cls.kitti_like(1024, 256)

    @property
    def hfov_rad(self) -> float:
        return 2.0 * math.atan(max(self.cx + 0.5, self.width - 0.5 - self.cx) / self.fx)


@dataclass(frozen=True)
class CameraMount:
    """Camera placement on the vehicle: offsets in V [m], height above ground [m], tilt [rad]."""

    forward_m: float = 0.0
    left_m: float = 0.0
    height_m: float = 1.65
    pitch_rad: float = 0.0
    roll_rad: float = 0.0


# Axes of the level camera expressed in the vehicle frame: cam x = -V_y, cam y = -V_z, cam z = V_x.
R_VEHICLE_FROM_LEVELCAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def R_levelcam_from_cam(pitch_rad: float, roll_rad: float) -> np.ndarray:
    """Rotation of a tilted camera relative to the level one (pitch about x, then roll about z)."""
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
    Rz = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
    return Rx @ Rz


def T_world_from_vehicle(xy, yaw_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) with p_world = R p_vehicle + t; the vehicle frame's origin is on the ground."""
    R = np.eye(3)
    R[:2, :2] = rot2(yaw_rad)
    return R, np.array([xy[0], xy[1], 0.0])


def T_world_from_cam(xy, yaw_rad: float, mount: CameraMount) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) with p_world = R p_cam + t for the camera on a vehicle at (xy, yaw)."""
    R_wv, t_wv = T_world_from_vehicle(xy, yaw_rad)
    R_vc = R_VEHICLE_FROM_LEVELCAM @ R_levelcam_from_cam(mount.pitch_rad, mount.roll_rad)
    t_vc = np.array([mount.forward_m, mount.left_m, mount.height_m])
    return R_wv @ R_vc, R_wv @ t_vc + t_wv


def project_points(xyz_world, xy, yaw_rad: float, K: np.ndarray, mount: CameraMount):
    """Project world points [N, 3] -> (uv [N, 2] px, depth [N] m along the optical axis)."""
    R_wc, t_wc = T_world_from_cam(xy, yaw_rad, mount)
    p_cam = (np.asarray(xyz_world, dtype=float) - t_wc) @ R_wc  # R^T (p - t), row-wise
    z = p_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (p_cam @ K.T)[:, :2] / z[:, None]
    return uv, z


def H_pixel_from_ground(xy, yaw_rad: float, K: np.ndarray, mount: CameraMount) -> np.ndarray:
    """Homography from world ground-plane points (x, y, 1) [m] to pixels (u, v, 1)."""
    R_wc, t_wc = T_world_from_cam(xy, yaw_rad, mount)
    R_cw = R_wc.T
    t_cw = -R_cw @ t_wc
    return K @ np.column_stack([R_cw[:, 0], R_cw[:, 1], t_cw])


def H_tilted_from_level(K: np.ndarray, mount: CameraMount) -> np.ndarray:
    """Homography mapping pixels of the level camera to those of the pitched / rolled camera."""
    R = R_levelcam_from_cam(mount.pitch_rad, mount.roll_rad)
    return K @ R.T @ np.linalg.inv(K)


# ----------------------------------------------------------------------------------------------
# Satellite tiles


@dataclass(frozen=True)
class TileGeoref:
    """Georeference of an orthographic tile.

    ``center_xy`` [m] is the world point at the tile centre; ``m_per_px`` the ground sampling;
    ``rotation_rad`` the world direction of the tile's +u axis (0 = north-up, u east, v south).
    """

    center_xy: tuple[float, float]
    m_per_px: float
    width: int
    height: int
    rotation_rad: float = 0.0

    def _axes(self) -> tuple[np.ndarray, np.ndarray]:
        c, s = math.cos(self.rotation_rad), math.sin(self.rotation_rad)
        return np.array([c, s]), np.array([s, -c])  # world directions of +u and +v

    @property
    def A_uv_from_xy(self) -> np.ndarray:
        """2x3 affine: uv = A @ (x, y, 1)."""
        eu, ev = self._axes()
        c = np.array([(self.width - 1) / 2.0, (self.height - 1) / 2.0])
        A = np.vstack([eu, ev]) / self.m_per_px
        return np.column_stack([A, c - A @ np.asarray(self.center_xy, dtype=float)])

    def uv_from_xy(self, xy) -> np.ndarray:
        xy = np.asarray(xy, dtype=float)
        A = self.A_uv_from_xy
        return xy @ A[:, :2].T + A[:, 2]

    def xy_from_uv(self, uv) -> np.ndarray:
        uv = np.asarray(uv, dtype=float)
        eu, ev = self._axes()
        c = np.array([(self.width - 1) / 2.0, (self.height - 1) / 2.0])
        d = (uv - c) * self.m_per_px
        return np.asarray(self.center_xy) + d[..., :1] * eu + d[..., 1:2] * ev

    def to_dict(self) -> dict:
        return {
            "center_xy_m": [float(self.center_xy[0]), float(self.center_xy[1])],
            "m_per_px": float(self.m_per_px),
            "width": int(self.width),
            "height": int(self.height),
            "rotation_rad": float(self.rotation_rad),
            "convention": "u along rotation_rad (east when 0), v 90 deg clockwise of u (south when 0);"
            " pixel (0,0) is the centre of the top-left pixel; the centre pixel (w-1)/2,(h-1)/2"
            " is center_xy_m",
        }
