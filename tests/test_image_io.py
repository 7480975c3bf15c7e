"""``ltodo.image_io``: what OpenCV reads comes back as RGB uint8 with a note; bad files get one
clear ImageReadError naming the file and why; PNG/JPEG writes by extension (16-bit PNG kept)."""

from __future__ import annotations

import logging
import struct
import zlib

import cv2
import numpy as np
import pytest

from ltodo import image_io


@pytest.fixture
def rgb():
    """A smooth RGB picture with a distinct colour per channel (so a BGR swap would show)."""
    y, x = np.mgrid[0:40, 0:60]
    return np.dstack([x * 4, y * 6, np.full_like(x, 200)]).astype(np.uint8)


def _cv_write(path, bgr_or_grey, params=()) -> None:
    """A file written by OpenCV itself (its own PNG filters and compression), not by image_io."""
    assert cv2.imwrite(str(path), bgr_or_grey, list(params))


def test_rgb_png_round_trip_is_exact_and_in_rgb_order(tmp_path, rgb):
    image_io.write(tmp_path / "a.png", rgb)
    back = image_io.read_rgb(tmp_path / "a.png")
    assert back.dtype == np.uint8 and np.array_equal(back, rgb)
    # stored as a normal RGB file: OpenCV (BGR) reading it sees the channels reversed
    assert np.array_equal(cv2.imread(str(tmp_path / "a.png"))[:, :, ::-1], rgb)


def test_png_written_by_opencv_reads(tmp_path, rgb):
    _cv_write(tmp_path / "cv.png", rgb[:, :, ::-1])
    assert np.array_equal(image_io.read_rgb(tmp_path / "cv.png"), rgb)


def test_jpeg_reads_close_to_the_original(tmp_path, rgb):
    image_io.write(tmp_path / "a.jpg", rgb)
    back = image_io.read_rgb(tmp_path / "a.jpg")
    assert back.shape == rgb.shape and back.dtype == np.uint8
    assert np.abs(back.astype(int) - rgb).mean() < 2.0  # quality 95 on a smooth picture


def test_rgba_drops_alpha_with_a_warning(tmp_path, rgb, caplog):
    rgba_bgr = np.dstack([rgb[:, :, ::-1], np.full(rgb.shape[:2], 7, np.uint8)])
    _cv_write(tmp_path / "a.png", rgba_bgr)
    with caplog.at_level(logging.INFO, "ltodo.image_io"):
        back = image_io.read_rgb(tmp_path / "a.png")
    assert np.array_equal(back, rgb)
    assert "alpha channel dropped" in caplog.text and "a.png" in caplog.text
    assert image_io.read_unchanged(tmp_path / "a.png").shape == (*rgb.shape[:2], 4)


def test_greyscale_is_expanded_with_a_note(tmp_path, rgb, caplog):
    grey = rgb[:, :, 0]
    image_io.write(tmp_path / "g.png", grey)
    with caplog.at_level(logging.INFO, "ltodo.image_io"):
        back = image_io.read_rgb(tmp_path / "g.png")
    assert back.shape == (*grey.shape, 3) and all(np.array_equal(back[:, :, c], grey) for c in range(3))
    assert "greyscale image expanded" in caplog.text


def test_16_bit_is_scaled_to_8_bit_with_a_warning(tmp_path, caplog):
    values = np.array([[0, 257, 32768, 65535]], np.uint16).repeat(3, axis=0)
    image_io.write(tmp_path / "d.png", values)
    assert image_io.read_unchanged(tmp_path / "d.png").dtype == np.uint16  # stored as 16-bit
    assert np.array_equal(image_io.read_unchanged(tmp_path / "d.png"), values)
    with caplog.at_level(logging.INFO, "ltodo.image_io"):
        back = image_io.read_rgb(tmp_path / "d.png")
    assert back[0, :, 0].tolist() == [0, 1, 128, 255]
    assert "16-bit image scaled to 8-bit" in caplog.text
    colour16 = np.dstack([values, values // 2, values // 4]).astype(np.uint16)
    _cv_write(tmp_path / "c.png", colour16[:, :, ::-1])
    assert image_io.read_rgb(tmp_path / "c.png")[0, 3].tolist() == [255, 127, 64]


@pytest.mark.parametrize("ext", [".bmp", ".tiff", ".webp"])
def test_other_formats_opencv_reads(tmp_path, rgb, ext):
    _cv_write(tmp_path / f"a{ext}", rgb[:, :, ::-1])
    assert np.array_equal(image_io.read_rgb(tmp_path / f"a{ext}"), rgb)


def _bad(tmp_path, rgb) -> dict:
    png = image_io.encode(rgb, ".png")
    jpg = image_io.encode(rgb, ".jpg")
    corrupt = bytearray(png)
    corrupt[60:70] = bytes(10)  # inside the IDAT chunk: its CRC no longer matches
    files = {
        "truncated.png": (png[: len(png) // 2], "truncated PNG"),
        "truncated.jpg": (jpg[: len(jpg) // 2], "truncated JPEG"),
        "corrupt.png": (bytes(corrupt), "corrupt PNG"),
        "notes.png": (b"these are my notes, not a picture\n", "not an image"),
        "empty.png": (b"", "empty file"),
    }
    for name, (data, _) in files.items():
        (tmp_path / name).write_bytes(data)
    return {name: why for name, (_, why) in files.items()}


def test_bad_files_raise_one_clear_error(tmp_path, rgb, capfd):
    for name, why in _bad(tmp_path, rgb).items():
        with pytest.raises(image_io.ImageReadError) as exc:
            image_io.read_rgb(tmp_path / name)
        assert str(exc.value).startswith(str(tmp_path / name) + ": ") and why in str(exc.value), exc.value
        assert isinstance(exc.value, ValueError)
    with pytest.raises(image_io.ImageReadError, match="no such file"):
        image_io.read_rgb(tmp_path / "missing.png")
    with pytest.raises(image_io.ImageReadError, match="is a directory"):
        image_io.read_rgb(tmp_path)
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # libpng's own "libpng error: ..." lines do not leak to stderr


def test_write_refuses_what_the_format_cannot_hold_and_writes_nothing(tmp_path, rgb):
    cases = [
        ("a.gif", rgb, "use .png, .jpg or .jpeg"),
        ("noext", rgb, "without an extension"),
        ("a.jpg", rgb.astype(np.uint16), "cannot write"),
        ("a.png", rgb.astype(np.float32), "cannot write"),
        ("a.png", np.zeros((0, 4, 3), np.uint8), "empty image"),
        ("a.png", np.zeros((4, 4, 4), np.uint8), "cannot write"),
    ]
    for name, img, why in cases:
        with pytest.raises(ValueError, match=why):
            image_io.write(tmp_path / name, img)
        assert not (tmp_path / name).exists()


def test_jpeg_written_under_either_extension(tmp_path, rgb):
    for name in ("a.jpg", "b.JPEG"):
        image_io.write(tmp_path / name, rgb)
        assert (tmp_path / name).read_bytes()[:3] == image_io.JPEG_MAGIC


def test_float_images_in_unit_range_are_scaled_others_refused():
    assert image_io.as_rgb8(np.full((2, 2), 1.0, np.float32))[0, 0].tolist() == [255, 255, 255]
    with pytest.raises(image_io.ImageReadError, match="outside"):
        image_io.as_rgb8(np.full((2, 2, 3), 2.0, np.float32), "x.tiff")


def _png_filter_types(data: bytes, height: int) -> set[int]:
    """The filter-type byte of every row of a non-interlaced PNG (read with zlib, to check the test)."""
    pos, idat = 8, b""
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos : pos + 4])
        if data[pos + 4 : pos + 8] == b"IDAT":
            idat += data[pos + 8 : pos + 8 + n]
        pos += 12 + n
    return set(np.frombuffer(zlib.decompress(idat), np.uint8).reshape(height, -1)[:, 0].tolist())


def mixed_filter_picture() -> np.ndarray:
    """Bands for which libpng picks each of the five row filters (none, sub, up, average, Paeth)."""
    rng = np.random.default_rng(1)
    w = 160
    img = np.zeros((120, w, 3), np.uint8)
    img[0:20] = rng.integers(0, 256, (1, w, 3))  # rows equal to the one above
    img[20:40] = 77  # flat
    y, x = np.mgrid[0:20, 0:w]
    img[40:60] = np.dstack([x * 3 + y * 5, x * 7, y * 11]) % 256  # gradients
    img[60:80] = rng.integers(0, 256, (20, w, 3))  # noise
    yy, xx = np.mgrid[0:40, 0:w]
    img[80:120, :, 0] = (np.sin(xx / 5) * np.cos(yy / 3) * 120 + 128).astype(np.uint8)
    img[80:120, :, 1] = (xx * yy) % 256
    return img


def test_png_with_every_filter_type_reads_exactly(tmp_path):
    img = mixed_filter_picture()
    # with no parameters OpenCV wrote only sub-filtered rows here; with a level set libpng picks all five
    _cv_write(tmp_path / "f.png", img[:, :, ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 9])
    assert _png_filter_types((tmp_path / "f.png").read_bytes(), img.shape[0]) == {0, 1, 2, 3, 4}
    assert np.array_equal(image_io.read_rgb(tmp_path / "f.png"), img)


def test_jpeg_truncation_is_found_past_a_thumbnail_and_trailing_data_is_allowed(tmp_path, rgb):
    jpg = image_io.encode(rgb, ".jpg")
    thumb = image_io.encode(rgb[::4, ::4], ".jpg")  # a complete JPEG, EOI and all, inside an APP1 segment
    app1 = b"\xff\xe1" + (len(thumb) + 2).to_bytes(2, "big") + thumb
    with_thumb = jpg[:2] + app1 + jpg[2:]
    assert np.array_equal(image_io.decode_rgb(with_thumb), image_io.decode_rgb(jpg))
    with pytest.raises(image_io.ImageReadError, match="truncated JPEG"):
        image_io.decode_rgb(with_thumb[: len(with_thumb) - 200])
    with pytest.raises(image_io.ImageReadError, match="header ends"):
        image_io.decode_rgb(jpg[:40])
    motion_photo = jpg + b"\x00\x00\x00\x18ftypmp42" + bytes(500)  # a video appended after the EOI
    assert image_io.decode_rgb(motion_photo).shape == rgb.shape
    png = image_io.encode(rgb, ".png")
    assert np.array_equal(image_io.decode_rgb(png + b"trailing"), rgb)
