"""Camera messages and numpy: sensor_msgs Image, CompressedImage and CameraInfo as drivers send
them.

Decoding turns every encoding a stereo driver sends into the 8-bit grey image the corner
detector reads: mono8, mono16 (its 8 highest bits in use: a 10- or 12-bit camera's too), rgb8 and bgr8 (luma), and the Bayer mosaics of
industrial cameras, demosaiced by OpenCV. ROS names a Bayer pattern by its first row and
column (bayer_rggb8: R at (0, 0)); OpenCV names it by the second row's second and third
pixels, so ROS's RGGB is OpenCV's BG (as cv_bridge maps them). CompressedImage is decoded with
cv2.imdecode; its `format` says the encoding before the first ';' (image_transport's
compressed plugin: "bgr8; png compressed bgr8").
"""

from __future__ import annotations

import cv2
import numpy as np
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from .messages import seconds_to_stamp

BAYER = {"bayer_rggb8": cv2.COLOR_BayerBG2GRAY, "bayer_bggr8": cv2.COLOR_BayerRG2GRAY,
         "bayer_gbrg8": cv2.COLOR_BayerGR2GRAY, "bayer_grbg8": cv2.COLOR_BayerGB2GRAY}
CHANNELS = {"mono8": 1, "8UC1": 1, "mono16": 2, "rgb8": 3, "bgr8": 3, **{b: 1 for b in BAYER}}
ENCODINGS = tuple(CHANNELS)
SUPPORTED = ", ".join(ENCODINGS)
# Where each colour of a Bayer pattern sits in the 2 x 2 cell: (row, column) of R, G, G, B.
_MOSAIC = {"bayer_rggb8": "RGGB", "bayer_bggr8": "BGGR", "bayer_gbrg8": "GBRG",
           "bayer_grbg8": "GRBG"}


def _grey(pixels: np.ndarray, encoding: str, big_endian: bool = False) -> np.ndarray:
    """Return uint8 grey (H, W) from decoded pixels in `encoding` ((H, W), (H, W, 3) or 16-bit)."""
    if encoding == "mono16":
        if pixels.dtype != np.uint16:
            pixels = pixels.view(">u2" if big_endian else "<u2")
        # A 10- or 12-bit camera fills the low bits of mono16: keep the 8 highest bits in use
        # (the upper byte of a 12-bit image is 0-15, where no corner is found).
        shift = max(0, int(pixels.max(initial=0)).bit_length() - 8)
        return (pixels >> shift).astype(np.uint8)
    if encoding in BAYER:
        return cv2.cvtColor(pixels, BAYER[encoding])
    if CHANNELS[encoding] == 3:
        return cv2.cvtColor(pixels, cv2.COLOR_RGB2GRAY if encoding == "rgb8" else
                            cv2.COLOR_BGR2GRAY)
    return np.ascontiguousarray(pixels)


def image_to_grey(msg: Image) -> np.ndarray:
    """Return (H, W) uint8 from an Image in any of ENCODINGS; ValueError naming what is wrong."""
    channels = CHANNELS.get(msg.encoding)
    if channels is None:
        raise ValueError(f"image encoding {msg.encoding!r} is not supported ({SUPPORTED})")
    data = np.frombuffer(msg.data, dtype=np.uint8)
    if msg.step < msg.width * channels or data.size < msg.step * msg.height:
        raise ValueError(f"image data is {data.size} bytes, expected {msg.step * msg.height}")
    rows = data[:msg.step * msg.height].reshape(msg.height, msg.step)[:, :msg.width * channels]
    if channels == 3:
        rows = rows.reshape(msg.height, msg.width, 3)
    elif channels == 2:
        rows = np.ascontiguousarray(rows)
    return _grey(rows, msg.encoding, bool(msg.is_bigendian))


def compressed_to_grey(msg: CompressedImage) -> np.ndarray:
    """Return (H, W) uint8 from a CompressedImage (PNG, JPEG, ... as OpenCV reads them)."""
    encoding = msg.format.split(";")[0].strip() or "bgr8"
    if "compressedDepth" in msg.format:
        raise ValueError(f"compressed format {msg.format!r} is a depth image, not supported")
    if encoding in ("png", "jpeg", "jpg"):          # a bare format: the plugin's old default
        encoding = "bgr8"
    if encoding not in CHANNELS:
        raise ValueError(f"compressed image encoding {encoding!r} (format {msg.format!r}) is not "
                         f"supported ({SUPPORTED})")
    pixels = cv2.imdecode(np.frombuffer(msg.data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if pixels is None:
        raise ValueError(f"compressed image ({msg.format!r}, {len(msg.data)} bytes) does not "
                         "decode")
    if pixels.ndim == 3 and pixels.shape[2] == 3:
        encoding = "bgr8"                  # OpenCV decodes colour as BGR, whatever was sent
    elif pixels.ndim == 3:
        raise ValueError(f"compressed image has {pixels.shape[2]} channels (1 or 3 supported)")
    elif pixels.dtype == np.uint16:
        encoding = "mono16"
    elif encoding not in BAYER:
        encoding = "mono8"
    return _grey(pixels, encoding)


def mosaic(bgr: np.ndarray, encoding: str) -> np.ndarray:
    """Return the Bayer mosaic (H, W) uint8 a sensor with pattern `encoding` records of a colour
    image (H, W, 3) in BGR: what a Bayer camera sends before demosaicing."""
    out = np.empty(bgr.shape[:2], dtype=np.uint8)
    channel = {"B": 0, "G": 1, "R": 2}
    for k, colour in enumerate(_MOSAIC[encoding]):
        r, c = divmod(k, 2)
        out[r::2, c::2] = bgr[r::2, c::2, channel[colour]]
    return out


def _pixels_in(grey: np.ndarray, encoding: str) -> np.ndarray:
    """Return the grey image's pixels as a camera sending `encoding` would (a grey scene: every
    colour of a Bayer mosaic records the same value, so the mosaic is the grey image)."""
    if encoding == "mono16":
        return grey.astype("<u2") << 8
    if CHANNELS[encoding] == 3:
        return np.repeat(grey[:, :, None], 3, axis=2)
    return grey


def encode_image(grey: np.ndarray, encoding: str, frame_id: str = "", stamp: float = 0.0) -> Image:
    """Return an Image of a grey (H, W) uint8 scene in `encoding` (any of ENCODINGS)."""
    if encoding not in CHANNELS:
        raise ValueError(f"image encoding {encoding!r} is not supported ({SUPPORTED})")
    pixels = np.ascontiguousarray(_pixels_in(grey, encoding))
    msg = Image()
    msg.header.stamp = seconds_to_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.height, msg.width = grey.shape
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = grey.shape[1] * CHANNELS[encoding]
    msg.data = pixels.tobytes()
    return msg


def compressed_image(image: Image, fmt: str = "png") -> CompressedImage:
    """Return the CompressedImage image_transport's compressed plugin would send of `image`
    (PNG is lossless; JPEG moves corners by its blocks and is not for measuring)."""
    pixels = np.frombuffer(image.data, dtype=np.uint8)
    channels = CHANNELS[image.encoding]
    if channels == 2:
        pixels = pixels.view("<u2").reshape(image.height, image.width)
    elif channels == 3:
        pixels = pixels.reshape(image.height, image.width, 3)
        if image.encoding == "rgb8":
            pixels = pixels[:, :, ::-1]
    else:
        pixels = pixels.reshape(image.height, image.width)
    ok, data = cv2.imencode(f".{fmt}", pixels)
    if not ok:
        raise ValueError(f"cannot encode a {image.encoding} image as {fmt}")
    msg = CompressedImage()
    msg.header = image.header
    sent = "bgr8" if image.encoding == "rgb8" else image.encoding
    msg.format = f"{sent}; {fmt} compressed {sent}"
    msg.data = data.tobytes()
    return msg


def camera_info(camera, frame_id: str = "") -> CameraInfo:
    """Return the CameraInfo of a rig camera (sensing.rig.CameraModel): size, K, D, R = I, P."""
    msg = CameraInfo()
    msg.header.frame_id = frame_id
    msg.width, msg.height = (int(v) for v in camera.image_size)
    d = np.asarray(camera.dist_coeffs, float).ravel()
    msg.distortion_model = "plumb_bob" if d.size <= 5 else "rational_polynomial"
    msg.d = [float(v) for v in d]
    msg.k = [float(v) for v in np.asarray(camera.camera_matrix, float).ravel()]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [float(v) for v in np.column_stack([camera.camera_matrix, np.zeros(3)]).ravel()]
    return msg


def camera_info_topic(image_topic: str) -> str:
    """Return the CameraInfo topic beside an image topic (image_transport's convention:
    /stereo/left/image_raw -> /stereo/left/camera_info)."""
    head, _, _ = image_topic.rpartition("/")
    return f"{head}/camera_info"
