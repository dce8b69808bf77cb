"""A robot's RGBDFrame as the orchestrator's `Frame`: how the bridge reads a frame before it plans it.

Images are decoded once here, so a bad one is the robot's error (a status naming the field), not the
orchestrator's 422; a lens's distortion is removed with OpenCV (`paca.framing.undistort`) before any
pixel is lifted through K. This is the bridge's part of reading a frame; the robot's part, pure
protobuf and numpy, is `proto.convert`.
"""

from __future__ import annotations

import base64

import numpy as np

from paca import codec
from paca.errors import InputError
from paca.framing import undistort
from proto import paca_pb2 as pb
from proto.convert import check_frame, depth_mm_png, intrinsics_from_calibration
from proto.http import Frame


def frame_to_http(frame: pb.RGBDFrame) -> Frame:
    """The orchestrator's Frame; images are decoded once here so a bad one is the robot's error, not a 422.

    A frame must mean what it says: colour as the sensor took it (an EXIF turn would turn neither
    depth nor K), a calibration for the frame's own size, and a lens's distortion removed (with
    OpenCV) before any pixel is lifted through K.
    """
    check_frame(frame)
    if (turn := codec.exif_orientation(frame.color.data, "rgbd.color")) != 1:
        raise InputError("rgbd.color", f"carries EXIF orientation {turn}: send the image as the sensor took it "
                                       "(depth and K are not turned with it)")
    color = base64.b64encode(frame.color.data).decode("ascii")
    rgb = codec.decode_rgb(color, "rgbd.color")
    h, w = rgb.shape[:2]
    depth = None
    if frame.HasField("depth"):
        depth = depth_mm_png(frame.depth)
        shape = codec.decode_gray(depth, "rgbd.depth").shape
        if shape != rgb.shape[:2]:
            raise InputError("rgbd.depth", f"is {shape[1]}x{shape[0]}, the color image {w}x{h}")
    cal = frame.calibration if frame.HasField("calibration") else None
    intrinsics = intrinsics_from_calibration(cal) if cal is not None else None
    if cal is not None and (cal.width or cal.height) and (cal.width, cal.height) != (w, h):
        field = "rgbd.calibration.width" if cal.width != w else "rgbd.calibration.height"
        raise InputError(field, f"calibration is for {cal.width}x{cal.height}, the color image is {w}x{h}: "
                                "send K for the frame as sent (scale it with the image)")
    if cal is not None and any(c != 0.0 for c in cal.D):
        if intrinsics is None:
            raise InputError("rgbd.calibration.K", "is needed to remove the lens distortion D")
        metres = None if depth is None else codec.decode_depth_mm(depth, "rgbd.depth")
        try:
            rgb, metres = undistort(rgb, metres, (intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy),
                                    list(cal.D), cal.distortion_model)
        except InputError as exc:
            raise InputError(f"rgbd.calibration.{exc.field}", exc.message) from None
        color = codec.encode_rgb(rgb)
        depth = None if metres is None else codec.encode_depth_mm(metres)
    return Frame(color=color, depth=depth, intrinsics=intrinsics)


def frame_arrays(frame: pb.RGBDFrame) -> tuple[np.ndarray, np.ndarray | None, tuple[float, float, float, float] | None]:
    """(rgb uint8, depth in metres or None, (fx, fy, cx, cy) or None) of a frame."""
    http = frame_to_http(frame)
    rgb = codec.decode_rgb(http.color, "rgbd.color")
    depth = codec.decode_depth_mm(http.depth, "rgbd.depth") if http.depth else None
    k = http.intrinsics
    return rgb, depth, (k.fx, k.fy, k.cx, k.cy) if k else None
