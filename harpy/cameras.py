"""A small table of common drone cameras: sensor size, focal length, video modes.

Values are the manufacturers' published specifications (sensor active area in mm, true focal
length in mm). In 16:9 video the sensor is cropped to its full width and 9/16 of it in height,
which is what the intrinsics of a video frame must use.

>>> cam = CAMERAS["dji-mavic-3e"]
>>> w, h = cam.video_sensor_mm(1920, 1080)
>>> round(h, 2)
9.73
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Camera:
    name: str
    vendor: str
    model: str
    focal_mm: float
    sensor_w_mm: float
    sensor_h_mm: float
    video_modes: tuple[tuple[int, int], ...] = ((3840, 2160), (1920, 1080))

    def video_sensor_mm(self, width: int, height: int) -> tuple[float, float]:
        """Active sensor area (w, h) in mm for frames of width x height (crop to the frame's aspect)."""
        aspect = width / height
        if self.sensor_w_mm / self.sensor_h_mm < aspect:
            return self.sensor_w_mm, self.sensor_w_mm / aspect
        return self.sensor_h_mm * aspect, self.sensor_h_mm

    def intrinsics(self, width: int, height: int) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) in pixels for frames of width x height, square pixels, centred."""
        sw, sh = self.video_sensor_mm(width, height)
        fx = self.focal_mm / sw * width
        fy = self.focal_mm / sh * height
        return fx, fy, width / 2.0, height / 2.0


CAMERAS: dict[str, Camera] = {c.name: c for c in (
    Camera("dji-mavic-3e", "DJI", "Mavic 3E wide (4/3 CMOS)", 12.29, 17.3, 13.0),
    Camera("dji-mavic-2-pro", "DJI", "Mavic 2 Pro (Hasselblad L1D-20c, 1\")", 10.26, 13.2, 8.8),
    Camera("dji-phantom-4-pro", "DJI", "Phantom 4 Pro (1\" CMOS)", 8.8, 13.2, 8.8, ((4096, 2160), (3840, 2160), (1920, 1080))),
    Camera("dji-mini-3-pro", "DJI", "Mini 3 Pro (1/1.3\" CMOS)", 6.72, 9.7, 7.3),
    Camera("dji-air-2s", "DJI", "Air 2S (1\" CMOS)", 8.38, 13.2, 8.8, ((5472, 3078), (3840, 2160), (1920, 1080))),
)}
