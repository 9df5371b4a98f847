"""ChArUco boards drawn on a panel's own pixel grid, and their detection in a capture.

A board's squares are a whole number of panel pixels, so each chessboard corner lies exactly on a pixel
corner: its position in panel pixels (corners at integers) is known exactly, and with the pixel pitch its
position in millimetres. The board is centred on the panel with a white quiet zone of at least one square.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from hwdisplay.errors import InputError

DICTIONARY = cv2.aruco.DICT_4X4_1000
MARKER_RATIO = 0.75
#: The fewest ChArUco corners the geometry step fits a homography to.
MIN_CORNERS = 12


@dataclass
class PanelBoard:
    """A ChArUco board on one panel.

    Attributes
    ----------
    board
        The OpenCV board (square length in panel pixels).
    squares
        ``(columns, rows)`` of squares.
    square_px
        Side of a square in panel pixels.
    origin
        Panel pixel ``(x, y)`` of the board's top-left corner.
    resolution
        The panel's ``(width, height)``.
    """

    board: cv2.aruco.CharucoBoard
    squares: tuple[int, int]
    square_px: int
    origin: tuple[int, int]
    resolution: tuple[int, int]

    @property
    def markers(self) -> int:
        """The ArUco markers on the board."""
        return len(self.board.getIds())

    def corners_px(self, ids: np.ndarray) -> np.ndarray:
        """The panel pixel positions (corners at integers) of the ChArUco corners ``ids``, ``(n, 2)``."""
        corners = np.asarray(self.board.getChessboardCorners(), dtype=np.float64)[np.ravel(ids), :2]
        return corners + np.asarray(self.origin, dtype=np.float64)

    def image(self, inverse: bool = False) -> np.ndarray:
        """The panel's 16-bit pattern ``(height, width, 3)``: the board on white, or its negative."""
        cols, rows = self.squares
        board = self.board.generateImage((cols * self.square_px, rows * self.square_px), marginSize=0, borderBits=1)
        out = np.full((self.resolution[1], self.resolution[0]), 255, dtype=np.uint8)
        x, y = self.origin
        out[y : y + board.shape[0], x : x + board.shape[1]] = board
        if inverse:
            out = 255 - out
        return np.repeat((out.astype(np.uint16) * 257)[..., None], 3, axis=2)


def panel_board(resolution: tuple[int, int], square_px: int | None = None, first_marker: int = 0) -> PanelBoard:
    """The largest board of ``square_px`` squares (default: about 1/10 of the panel's shorter side, at least
    8 px) that leaves a quiet zone of one square on every side; marker ids from ``first_marker`` on (each panel
    its own, so a board seen through another panel is never taken for it)."""
    width, height = resolution
    square = square_px or max(8, min(width, height) // 10)
    cols, rows = width // square - 2, height // square - 2
    if cols < 3 or rows < 3:
        raise InputError(f"a {width}x{height} panel is too small for a ChArUco board of {square} px squares "
                         "(needs 5 squares on each side)")
    dictionary = cv2.aruco.getPredefinedDictionary(DICTIONARY)
    count = (cols * rows) // 2
    if first_marker + count > dictionary.bytesList.shape[0]:
        raise InputError(f"ChArUco boards of {cols}x{rows} squares on every panel need more than the "
                         f"{dictionary.bytesList.shape[0]} markers of the dictionary (use larger squares)")
    ids = np.arange(first_marker, first_marker + count, dtype=np.int32)
    board = cv2.aruco.CharucoBoard((cols, rows), float(square), MARKER_RATIO * square, dictionary, ids)
    origin = ((width - cols * square) // 2, (height - rows * square) // 2)
    return PanelBoard(board, (cols, rows), square, origin, resolution)


@dataclass
class Detection:
    """The corners of a board found in a capture: ``ids`` and camera pixel positions ``image_px`` ``(n, 2)``
    (pixel centres at integers), and how many of the board's markers were seen."""

    ids: np.ndarray
    image_px: np.ndarray
    markers_seen: int


def to_grey8(capture: np.ndarray, negative: np.ndarray | None = None) -> np.ndarray:
    """A capture (RGB float in [0, 1]) as 8-bit grey for detection, stretched to its 99.5th percentile; with
    the capture of the ``negative`` pattern, their difference mapped to 0…255 (an edge is where the two
    captures agree, whatever the camera's response: a gamma-encoding camera does not move it)."""
    grey = np.asarray(capture, dtype=np.float32)
    grey = grey.mean(axis=-1) if grey.ndim == 3 else grey
    if negative is not None:
        other = np.asarray(negative, dtype=np.float32)
        grey = grey - (other.mean(axis=-1) if other.ndim == 3 else other)
        top = max(float(np.percentile(np.abs(grey), 99.5)), 1e-6)
        return np.clip((grey / top + 1.0) * 127.5 + 0.5, 0, 255).astype(np.uint8)
    top = max(float(np.percentile(grey, 99.5)), 1e-6)
    return np.clip(grey * (255.0 / top) + 0.5, 0, 255).astype(np.uint8)


def detect(board: PanelBoard, capture: np.ndarray, panel: str, name: str,
           negative: np.ndarray | None = None) -> Detection:
    """The board's ChArUco corners in ``capture`` (``cv2.aruco.CharucoDetector``, subpixel), on its
    difference from the capture of the board's ``negative`` where given (:func:`to_grey8`).

    Raises
    ------
    InputError
        If fewer than :data:`MIN_CORNERS` corners are found; the message names the panel and how many of
        the board's markers were seen.
    """
    detector_parameters = cv2.aruco.DetectorParameters()
    detector_parameters.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    charuco_parameters = cv2.aruco.CharucoParameters()
    charuco_parameters.minMarkers = 2
    detector = cv2.aruco.CharucoDetector(board.board, charuco_parameters, detector_parameters)
    grey = to_grey8(capture, negative)
    corners, ids, _, marker_ids = detector.detectBoard(grey)
    seen = 0 if marker_ids is None else len(marker_ids)
    found = 0 if ids is None else len(ids)
    if found < MIN_CORNERS:
        raise InputError(f"panel {panel!r}: ChArUco board not found in capture {name!r} ({seen} of its "
                         f"{board.markers} markers seen, {found} corners; need {MIN_CORNERS}): is the panel in the "
                         "camera's view, in focus, and are the other panels open?")
    corners = cv2.cornerSubPix(grey, np.asarray(corners, dtype=np.float32), (4, 4), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4))
    return Detection(np.ravel(ids).astype(np.int64), corners.reshape(-1, 2).astype(np.float64), seen)
