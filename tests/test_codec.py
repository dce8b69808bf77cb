import base64
import io

import numpy as np
import pytest
from PIL import Image

from paca import codec
from paca.errors import InputError


def b64(img: Image.Image, fmt: str = "PNG", **kw) -> str:
    buf = io.BytesIO()
    img.save(buf, format=fmt, **kw)
    return base64.b64encode(buf.getvalue()).decode()


def test_huge_image_is_refused_from_its_header():
    big = Image.new("L", (5000, 5000))  # compresses to a few KB, 25 M pixels once decoded
    with pytest.raises(InputError, match="more than") as err:
        codec.decode_rgb(b64(big), "frame.color")
    assert err.value.field == "frame.color"


def test_exif_orientation_is_applied():
    img = Image.new("RGB", (64, 48), (200, 10, 10))
    exif = Image.Exif()
    exif[0x0112] = 6  # rotate 90 degrees to display
    assert codec.decode_rgb(b64(img, "JPEG", exif=exif.tobytes())).shape == (64, 48, 3)


@pytest.mark.parametrize("mode", ["P", "LA", "RGBA", "CMYK", "1", "L"])
def test_other_colour_modes_decode_to_rgb(mode):
    img = Image.new("RGB", (16, 8), (10, 200, 30)).convert(mode)
    fmt = "JPEG" if mode == "CMYK" else "PNG"
    assert codec.decode_rgb(b64(img, fmt)).shape == (8, 16, 3)


def test_masks_maps_and_depth_round_trip():
    mask = np.zeros((5, 7), bool)
    mask[1:3, 2:5] = True
    assert np.array_equal(codec.decode_mask(codec.encode_mask(mask), "m"), mask)
    m = np.linspace(0, 1, 35, dtype=np.float32).reshape(5, 7)
    assert np.abs(codec.decode_map(codec.encode_map(m), "m") - m).max() <= 0.5 / 65535 + 1e-7
    depth = np.array([[0.0, 0.4567], [1.2, 65.535]], dtype=np.float32)
    assert np.allclose(codec.decode_depth_mm(codec.encode_depth_mm(depth), "d"), depth, atol=5e-4)
    with pytest.raises(InputError, match="16-bit"):
        codec.decode_depth_mm(codec.encode_mask(mask), "real.depth")


def bomb(side: int = 60000, depth16: bool = False) -> bytes:
    """A PNG of about 100 bytes whose header declares side x side pixels: a decompression bomb."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", side, side, 16 if depth16 else 8, 0 if depth16 else 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(b"\x00" * 64)) + \
        chunk(b"IEND", b"")


def test_a_decompression_bomb_is_bad_input_on_every_decoder():
    raw = bomb()
    assert len(raw) < 120
    data = base64.b64encode(raw).decode()
    for decode in (codec.decode_rgb, lambda d, f: codec.decode_gray(d, f), codec.image_size,
                   lambda d, f: codec.exif_orientation(base64.b64decode(d), f)):
        with pytest.raises(InputError) as err:
            decode(data, "frame.color")
        assert err.value.field == "frame.color", err.value
        assert "exceeds limit" in err.value.message or "more than" in err.value.message, err.value
    with pytest.raises(InputError, match="more than 16777216 pixels"):  # under PIL's own limit, over ours
        codec.exif_orientation(bomb(8000), "frame.color")
