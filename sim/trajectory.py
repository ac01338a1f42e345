"""Recorded ego trajectories: CSV on disk, replayed (interpolated) without SUMO."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

import frames
from errors import CvloopError

COLUMNS = ("time_s", "x_m", "y_m", "yaw_rad", "speed_mps")


@dataclass
class Trajectory:
    """Ego poses over time (geometric centre, world frame); arrays of equal length."""

    time_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray
    speed_mps: np.ndarray

    @classmethod
    def from_states(cls, states) -> "Trajectory":
        """From a sequence of :class:`sim.traffic.EgoState`."""
        a = np.array([(s.time_s, s.xy[0], s.xy[1], s.yaw_rad, s.speed_mps) for s in states], float).reshape(-1, 5)
        return cls(*a.T)

    def __len__(self) -> int:
        return len(self.time_s)

    @property
    def xy(self) -> np.ndarray:
        return np.column_stack([self.x_m, self.y_m])

    def save_csv(self, path: str | Path) -> Path:
        path = Path(path)
        np.savetxt(path, np.column_stack([getattr(self, c) for c in COLUMNS]), delimiter=",",
                   header=",".join(COLUMNS), comments="", fmt="%.6f")
        return path

    @classmethod
    def load_csv(cls, path: str | Path) -> "Trajectory":
        path = Path(path)
        try:
            with open(path) as fh:
                header = fh.readline().strip().split(",")
            if tuple(header) != COLUMNS:
                raise CvloopError(f"{path}: expected columns {','.join(COLUMNS)}, got {','.join(header)}")
            a = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        except (OSError, ValueError) as exc:
            raise CvloopError(f"cannot read trajectory {path}: {exc}") from None
        return cls(*a.T)

    def pose_at(self, t_s: float) -> tuple[np.ndarray, float]:
        """Interpolated (xy [m], yaw [rad]) at time ``t_s`` (clamped to the recording)."""
        yaw = np.unwrap(self.yaw_rad)
        x = np.interp(t_s, self.time_s, self.x_m)
        y = np.interp(t_s, self.time_s, self.y_m)
        return np.array([x, y]), float(frames.wrap_pi(np.interp(t_s, self.time_s, yaw)))
