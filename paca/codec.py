"""Wire encodings of images, masks and maps: base64 PNG everywhere, so any client can decode them.

- RGB: 8-bit PNG (JPEG accepted on input).
- Masks: 8-bit grey PNG, 255 inside, 0 outside.
- Maps in [0, 1]: 16-bit grey PNG, value = round(map * 65535).
- Depth: 16-bit grey PNG in millimetres, 0 = no reading (RealSense and ROS compressedDepth).
"""

from __future__ import annotations

import base64
import binascii
import io

import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

from paca.errors import InputError

MAX_PIXELS = 4096 * 4096  # checked from the header, before any pixel is decoded


def b64decode(data: str, field: str) -> bytes:
    if not isinstance(data, str) or not data:
        raise InputError(field, "must be a non-empty base64 string")
    if data.startswith("data:") and "," in data:
        data = data.split(",", 1)[1]  # accept data URLs
    try:
        return base64.b64decode(data, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise InputError(field, f"is not valid base64 ({exc})") from exc


_UNREADABLE = (UnidentifiedImageError, OSError, Image.DecompressionBombError, SyntaxError)


def _header(raw: bytes, field: str) -> Image.Image:
    """The image with its header read and no pixel decoded: format and pixel count checked."""
    try:
        img = Image.open(io.BytesIO(raw))
    except _UNREADABLE as exc:
        raise InputError(field, f"is not a decodable PNG or JPEG image ({exc})") from exc
    if img.format not in ("PNG", "JPEG", "MPO"):  # MPO: the multi-picture JPEG many cameras write
        raise InputError(field, f"must be PNG or JPEG, got {img.format}")
    if img.width * img.height > MAX_PIXELS:
        raise InputError(field, f"is {img.width}x{img.height}, more than {MAX_PIXELS} pixels")
    return img


def image_size(data: str, field: str) -> tuple[int, int]:
    """(width, height) of a base64 image from its header alone, before paying for its pixels."""
    return _header(b64decode(data, field), field).size


def _open(raw: bytes, field: str) -> Image.Image:
    img = _header(raw, field)
    try:
        img.load()
    except _UNREADABLE as exc:
        raise InputError(field, f"is not a decodable PNG or JPEG image ({exc})") from exc
    return ImageOps.exif_transpose(img)  # JPEGs from cameras: the orientation they are shown in


def exif_orientation(raw: bytes, field: str = "image") -> int:
    """The EXIF orientation tag of an encoded image (1, upright, when it has none), read after the header's checks:
    a 100-byte PNG declaring 60000x60000 pixels is bad input like any other, not an error of the caller."""
    img = _header(raw, field)
    try:
        return int(img.getexif().get(0x0112, 1))
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError):
        return 1  # an unreadable EXIF block: decoding the pixels says whether the image is


def decode_rgb(data: str, field: str = "image") -> np.ndarray:
    img = _open(b64decode(data, field), field)
    return np.asarray(img.convert("RGB"), dtype=np.uint8)


def decode_gray(data: str, field: str) -> np.ndarray:
    """8- or 16-bit single-channel PNG as an integer array (uint8 or uint16)."""
    img = _open(b64decode(data, field), field)
    if img.mode in ("I;16", "I;16B", "I;16L", "I"):
        return np.asarray(img, dtype=np.uint32).astype(np.uint16)
    if img.mode == "L":
        return np.asarray(img, dtype=np.uint8)
    if img.mode in ("1", "P", "LA"):
        return np.asarray(img.convert("L"), dtype=np.uint8)
    raise InputError(field, f"must be a single-channel PNG, got mode {img.mode}")


def _png(img: Image.Image) -> str:
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return base64.b64encode(buf.getvalue()).decode("ascii")


def encode_rgb(rgb: np.ndarray) -> str:
    return _png(Image.fromarray(np.ascontiguousarray(rgb, dtype=np.uint8), mode="RGB"))


def encode_mask(mask: np.ndarray) -> str:
    return _png(Image.fromarray(np.where(mask, 255, 0).astype(np.uint8), mode="L"))


def decode_mask(data: str, field: str) -> np.ndarray:
    raw = decode_gray(data, field)
    return raw >= (128 if raw.dtype == np.uint8 else 32768)


def encode_u16(values: np.ndarray) -> str:
    return _png(Image.fromarray(np.ascontiguousarray(values, dtype=np.uint16)))


def encode_map(m: np.ndarray) -> str:
    return encode_u16(np.round(np.clip(m, 0.0, 1.0) * 65535.0))


def decode_map(data: str, field: str) -> np.ndarray:
    return decode_gray(data, field).astype(np.float32) / 65535.0


def encode_relative_depth(depth: np.ndarray) -> str:
    """Relative depth in [0, 1] as value / 65535; 0 is no value (NaN), so a value rounds to at least 1."""
    depth = np.asarray(depth, dtype=np.float64)
    values = np.clip(np.round(np.clip(np.nan_to_num(depth, nan=0.0), 0.0, 1.0) * 65535.0), 1, 65535)
    return encode_u16(np.where(np.isnan(depth), 0, values))


def decode_relative_depth(data: str, field: str) -> np.ndarray:
    raw = decode_gray(data, field)
    if raw.dtype != np.uint16:
        raise InputError(field, "must be a 16-bit PNG (value / 65535, 0 = no value)")
    return np.where(raw == 0, np.nan, raw.astype(np.float32) / 65535.0).astype(np.float32)


def encode_depth_mm(depth_m: np.ndarray) -> str:
    depth = np.nan_to_num(np.asarray(depth_m, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    return encode_u16(np.clip(np.round(depth * 1000.0), 0, 65535))


def decode_depth_mm(data: str, field: str) -> np.ndarray:
    """Depth in metres (float32), 0 where the sensor gave no reading."""
    raw = decode_gray(data, field)
    if raw.dtype != np.uint16:
        raise InputError(field, "must be a 16-bit PNG in millimetres")
    return raw.astype(np.float32) / 1000.0
