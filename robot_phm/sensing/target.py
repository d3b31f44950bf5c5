"""The measured target: a ChArUco plate and its nominal offset from the flange.

The target frame is OpenCV's board frame: origin at the board's outer corner, x along the squares_x
direction, y along squares_y, z into the board, so the printed face looks along -z.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..io.config_file import ConfigError, load_yaml, read_transform, transform_to_dict

TARGET_FORMAT = "robot_phm.charuco_target"
TARGET_VERSION = 1


@dataclass(frozen=True)
class CharucoTarget:
    """A ChArUco board (lengths in m) mounted on the flange at flange_from_target."""

    squares_x: int
    squares_y: int
    square_length: float
    marker_length: float
    dictionary: str
    flange_from_target: np.ndarray     # (4, 4)
    plate_thickness: float = 0.005
    plate_margin: float = 0.01

    @property
    def size(self) -> tuple[float, float]:
        return self.squares_x * self.square_length, self.squares_y * self.square_length

    @property
    def centre(self) -> np.ndarray:
        """Return the board centre (3,) m in the target frame."""
        w, h = self.size
        return np.array([w / 2, h / 2, 0.0])

    @property
    def centre_in_flange(self) -> np.ndarray:
        """Return the board centre (3,) m in the flange frame (nominal mounting)."""
        return self.flange_from_target[:3, :3] @ self.centre + self.flange_from_target[:3, 3]

    def outline(self) -> np.ndarray:
        """Return the four outer corners of the printed board (4, 3) m in the target frame."""
        w, h = self.size
        return np.array([[0, 0, 0], [w, 0, 0], [w, h, 0], [0, h, 0]], dtype=float)

    def chessboard_corners(self) -> np.ndarray:
        """Return the inner chessboard corners (N, 3) m in OpenCV's ChArUco id order."""
        ix, iy = np.meshgrid(np.arange(1, self.squares_x), np.arange(1, self.squares_y))
        pts = np.column_stack([ix.ravel(), iy.ravel(), np.zeros(ix.size)])
        return pts * self.square_length


def load_target(path) -> CharucoTarget:
    """Return the target described by a robot_phm.charuco_target YAML file."""
    doc = load_yaml(path, TARGET_FORMAT)
    board = doc.section("board")
    squares_x, squares_y = board.integer("squares_x", minimum=3), board.integer("squares_y", minimum=3)
    square = board.number("square_length", minimum=1e-4)
    marker = board.number("marker_length", minimum=1e-4)
    if marker >= square:
        raise ConfigError(f"{board.where}: marker_length {marker:g} m must be smaller than "
                          f"square_length {square:g} m")
    plate = doc.section("plate", {})
    return CharucoTarget(squares_x, squares_y, square, marker, board.text("dictionary"),
                         read_transform(doc.section("flange_from_target")),
                         plate.number("thickness", 0.005, minimum=0.0),
                         plate.number("margin", 0.01, minimum=0.0))


def target_to_dict(target: CharucoTarget) -> dict:
    return {"format": TARGET_FORMAT, "version": TARGET_VERSION,
            "board": {"squares_x": target.squares_x, "squares_y": target.squares_y,
                      "square_length": target.square_length,
                      "marker_length": target.marker_length, "dictionary": target.dictionary},
            "plate": {"thickness": target.plate_thickness, "margin": target.plate_margin},
            "flange_from_target": transform_to_dict(target.flange_from_target)}
