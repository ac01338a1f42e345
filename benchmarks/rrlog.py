"""Everything rerun: the recording of a run (``run.rrd``) and its default blueprint.

Timelines: ``step`` (sequence) and ``sim_time`` (duration, seconds). Entities:
``errors/{lateral_m,longitudinal_m,heading_deg}`` and ``baseline_odometry/...`` (scalars, one per
step); ``map/image`` (the satellite map, static), ``map/{truth,odometry,estimate}`` (trajectory line
strips in map pixels, static at the end, plus the current positions per step); ``camera/ground``
(the ground image at each fix); ``tile/image`` (the tile with the localizer's probability map
blended in, prior / fix / truth marked). Pinned to rerun-sdk 0.41 (see pyproject).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

import frames

TIMELINES = ("step", "sim_time")
SERIES = ("lateral_m", "longitudinal_m", "heading_deg")
COLOURS = {"truth": (40, 220, 40), "odometry": (250, 160, 0), "estimate": (230, 40, 230)}


def blueprint(closed: bool = False) -> rrb.Blueprint:
    series = [rrb.TimeSeriesView(origin="errors", name="errors (localizer)"),
              rrb.TimeSeriesView(origin="baseline_odometry", name="errors (odometry only)")]
    if closed:
        series.append(rrb.TimeSeriesView(origin="control", name="closed control: offset from the lane centre"))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="map", name="satellite map + trajectories"),
            rrb.Vertical(
                rrb.Spatial2DView(origin="camera", name="ground camera"),
                rrb.Spatial2DView(origin="tile", name="tile + probability map"),
                *series,
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class RunRecorder:
    """Writes one run's recording to ``path`` as it goes (flushed by :meth:`close`)."""

    def __init__(self, path: Path, map_rgb: np.ndarray, map_geo: frames.TileGeoref, app: str = "crossview-loop",
                 max_map_px: int = 2048, closed: bool = False) -> None:
        self.rec = rr.RecordingStream(app)
        self.rec.save(str(path), default_blueprint=blueprint(closed))
        scale = min(1.0, max_map_px / max(map_rgb.shape[:2]))
        small = cv2.resize(map_rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale < 1 else map_rgb
        self.map_scale = scale
        self.map_geo = map_geo
        self.rec.log("map/image", rr.EncodedImage(contents=_jpeg(small), media_type="image/jpeg"), static=True)
        for group in ("errors", "baseline_odometry"):
            for name in SERIES:
                self.rec.log(f"{group}/{name}", rr.SeriesLines(names=name), static=True)

    def _map_px(self, xy) -> np.ndarray:
        return self.map_geo.uv_from_xy(np.asarray(xy, float)) * self.map_scale

    def step(self, i: int, time_s: float, errors, odometry_errors, truth_xy, odo_xy, est_xy,
             control: dict | None = None) -> None:
        r = self.rec
        r.set_time("step", sequence=i)
        r.set_time("sim_time", duration=float(time_s))
        lon, lat, head = errors
        for name, v in zip(SERIES, (lat, lon, head)):
            r.log(f"errors/{name}", rr.Scalars(float(v)))
        blon, blat, bhead = odometry_errors
        for name, v in zip(SERIES, (blat, blon, bhead)):
            r.log(f"baseline_odometry/{name}", rr.Scalars(float(v)))
        pts = self._map_px(np.array([truth_xy, odo_xy, est_xy]))
        r.log(
            "map/now", rr.Points2D(pts, colors=[COLOURS["truth"], COLOURS["odometry"], COLOURS["estimate"]], radii=4.0)
        )
        if control is not None:
            r.log("control/lane_offset_m", rr.Scalars(float(control["lane_offset_m"])))
            if control["lane_departure"] or control["off_road"] or control["collision"]:
                what = [k for k in ("lane_departure", "off_road", "collision") if control[k]]
                r.log("control/events", rr.TextLog(", ".join(what), level="WARN"))

    def particles(self, xy: np.ndarray, max_n: int = 300) -> None:
        """The filter's particles over the map (a subsample), at the current step."""
        xy = np.asarray(xy, float)[:: max(1, len(xy) // max_n)]
        self.rec.log("map/particles", rr.Points2D(self._map_px(xy), colors=[(60, 160, 255)], radii=1.5))

    def fix(
        self,
        ground: np.ndarray,
        tile: np.ndarray,
        geo: frames.TileGeoref,
        prob: np.ndarray | None,
        prior_xy,
        fix_xy,
        truth_xy,
        accepted: bool,
    ) -> None:
        self.rec.log("camera/ground", rr.EncodedImage(contents=_jpeg(ground), media_type="image/jpeg"))
        over = tile.astype(np.float32)
        if prob is not None and prob.max() > 0:
            heat = cv2.applyColorMap(np.uint8(255 * prob / prob.max()), cv2.COLORMAP_JET)[..., ::-1]
            w = (prob / prob.max())[..., None] ** 0.5 * 0.6
            over = over * (1 - w) + heat.astype(np.float32) * w
        over = np.clip(over, 0, 255).astype(np.uint8)
        for xy, col in (
            (prior_xy, COLOURS["odometry"]),
            (fix_xy, COLOURS["estimate"] if accepted else (128, 128, 128)),
            (truth_xy, COLOURS["truth"]),
        ):
            u, v = np.round(geo.uv_from_xy(np.asarray(xy, float))).astype(int)
            cv2.circle(over, (int(u), int(v)), 6, col, 2, cv2.LINE_AA)
        self.rec.log("tile/image", rr.EncodedImage(contents=_jpeg(over), media_type="image/jpeg"))

    def trajectories(self, truth_xy: np.ndarray, odo_xy: np.ndarray, est_xy: np.ndarray) -> None:
        for name, xy in (("truth", truth_xy), ("odometry", odo_xy), ("estimate", est_xy)):
            if len(xy) > 1:
                self.rec.log(
                    f"map/{name}", rr.LineStrips2D([self._map_px(xy)], colors=[COLOURS[name]], radii=1.5), static=True
                )

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


def _jpeg(rgb: np.ndarray, quality: int = 85) -> bytes:
    ok, enc = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality])
    return enc.tobytes()


def read_scalars(path: Path) -> dict[str, list[tuple[int, float]]]:
    """Scalar series of a recording: entity path -> [(step, value), ...] (rerun's own reader)."""
    from rerun.chunk import RrdReader

    out: dict[str, list[tuple[int, float]]] = {}
    for chunk in RrdReader(str(path)).stream():
        rb = chunk.to_record_batch()
        if "Scalars:scalars" not in rb.schema.names or "step" not in rb.schema.names:
            continue
        steps = rb.column("step").to_pylist()
        vals = rb.column("Scalars:scalars").to_pylist()
        series = out.setdefault(str(chunk.entity_path), [])
        series.extend((int(s), float(v[0])) for s, v in zip(steps, vals))
    return {k: sorted(v) for k, v in out.items()}
