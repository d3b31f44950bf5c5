"""Camera messages as drivers send them: encodings, Bayer mosaics, compressed images, CameraInfo."""

from dataclasses import replace

import cv2
import numpy as np
import pytest
from sensor_msgs.msg import CompressedImage

from robot_phm.io.config_file import config_path
from robot_phm.io.images import (BAYER, ENCODINGS, camera_info, camera_info_topic,
                                 compressed_image, compressed_to_grey, encode_image,
                                 image_to_grey, mosaic)
from robot_phm.sensing.rig import load_rig


@pytest.fixture(scope="module")
def grey():
    rng = np.random.default_rng(3)
    return cv2.GaussianBlur(rng.integers(0, 256, (64, 80)).astype(np.uint8), (0, 0), 1.0)


def test_every_encoding_of_a_grey_scene_decodes_to_it(grey):
    for encoding in ENCODINGS:
        msg = encode_image(grey, encoding, "left", 3.25)
        assert msg.header.stamp.sec == 3 and msg.header.stamp.nanosec == 250_000_000
        decoded = image_to_grey(msg)
        # PNG is lossless: the compressed transport gives the same pixels.
        assert np.array_equal(compressed_to_grey(compressed_image(msg)), decoded), encoding
        if encoding in BAYER:       # demosaicing interpolates: close, not equal
            error = np.sqrt(np.mean((decoded.astype(float) - grey) ** 2))
            assert error < 8.0, encoding
        else:
            assert np.array_equal(decoded, grey), encoding


def test_a_10_or_12_bit_camera_in_mono16_decodes_to_its_full_range(grey):
    """A 12-bit camera's mono16 holds 0-4095: its upper byte alone is 0-15, where no corner is
    found. Decoded, it is the scene (to the bits dropped), as a 16-bit image is."""
    for bits in (10, 12, 16):
        pixels = (grey.astype(np.uint16) << (bits - 8)) | np.uint16((1 << (bits - 8)) - 1)
        msg = encode_image(grey, "mono16", "left", 1.0)
        msg.data = pixels.astype("<u2").tobytes()
        decoded = image_to_grey(msg)
        assert np.array_equal(decoded, grey), bits


def test_bayer_patterns_are_demosaiced_as_ros_names_them():
    # A colour scene: a red half and a blue half, smooth inside each. ROS names the pattern by
    # its first 2 x 2 cell (bayer_rggb8: R at row 0, column 0); a pattern read with the wrong
    # OpenCV code swaps red and blue, whose luma weights differ (0.299 and 0.114).
    bgr = np.zeros((40, 40, 3), np.uint8)
    bgr[:, :20] = (0, 0, 220)
    bgr[:, 20:] = (220, 0, 0)
    luma = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype(float)
    inside = (slice(4, 36), np.r_[4:16, 24:36])
    for encoding in BAYER:
        msg = encode_image(np.zeros((40, 40), np.uint8), encoding)
        msg.data = mosaic(bgr, encoding).tobytes()
        decoded = image_to_grey(msg).astype(float)
        assert np.abs(decoded - luma)[inside].max() <= 2, encoding
        swapped = mosaic(bgr[:, :, ::-1], encoding)           # red and blue exchanged
        msg.data = swapped.tobytes()
        assert np.abs(image_to_grey(msg).astype(float) - luma)[inside].max() > 20, encoding


def test_bad_images_are_refused_by_name(grey):
    msg = encode_image(grey, "mono8")
    msg.encoding = "yuv422"
    with pytest.raises(ValueError, match="encoding 'yuv422' is not supported"):
        image_to_grey(msg)
    msg = encode_image(grey, "bgr8")
    msg.data = msg.data[:100]
    with pytest.raises(ValueError, match="image data is 100 bytes, expected 15360"):
        image_to_grey(msg)
    junk = CompressedImage(format="mono8; png compressed mono8", data=b"\x89PNG not really")
    with pytest.raises(ValueError, match="does not decode"):
        compressed_to_grey(junk)
    with pytest.raises(ValueError, match="depth image"):
        compressed_to_grey(CompressedImage(format="16UC1; compressedDepth png", data=b""))
    with pytest.raises(ValueError, match="'yuv422'"):
        compressed_to_grey(CompressedImage(format="yuv422; png compressed", data=b""))


def test_camera_info_is_compared_with_the_rig_file():
    rig = load_rig(config_path("stereo_rig.yaml"))
    info = camera_info(rig.left, "left")
    assert info.width == 1280 and info.height == 1024 and info.distortion_model == "plumb_bob"
    assert rig.left.differences((info.width, info.height), info.k, info.d) == []
    other = replace(rig.left, camera_matrix=rig.left.camera_matrix + [[2.0, 0, 0], [0, 0, 0],
                                                                     [0, 0, 0]])
    found = rig.left.differences((1280, 1024), camera_info(other).k, info.d)
    assert found == ["fx 1802.00 px against the rig file's 1800.00 px"]
    d = list(info.d)
    d[0] += 0.01
    found = rig.left.differences((640, 512), info.k, d)
    assert found[0] == "image size 640x512 px against the rig file's 1280x1024"
    assert found[1].startswith("distortion k1 ")
    # An uncalibrated driver sends K = 0: only its image size can be compared.
    assert rig.left.differences((1280, 1024), [0.0] * 9, []) == []
    assert camera_info_topic("/stereo/left/image_raw") == "/stereo/left/camera_info"
