"""MiLSD: a learned line-segment detector (int8, the same bits as on a Cortex-M7)."""

import os
from typing import List, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

DEFAULT_THRESHOLD: float

ModelSource = Union[None, str, os.PathLike, bytes]

class Detector:
    """Parses its model once and keeps its buffers; detect() releases the GIL.

    model: a path to a .milsd file, its bytes, or None for the embedded default model.
    threshold: minimum final score in [0, 1] (with verify: verifier x length prior x center score).
    top_k: most segments per image, 1 to 16384.
    """

    def __init__(
        self,
        model: ModelSource = None,
        tta: bool = False,
        verify: bool = False,
        threshold: float = 0.25,
        top_k: int = 300,
    ) -> None: ...
    def detect(self, image: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
        """Segments of a uint8 image, HxW (gray) or HxWx3 (RGB; OpenCV users pass
        cv2.cvtColor(img, cv2.COLOR_BGR2RGB) or a gray image), any strides: a float32
        array (N, 5) of x1, y1, x2, y2 in image pixels and the score, best first."""
    def layers(self, frame: npt.NDArray[np.uint8]) -> List[npt.NDArray[np.int8]]:
        """The int8 output (C, H, W) of every layer on a frame (see frame()), the last
        the head's maps: to check another runtime against the engine layer by layer."""
    def decode(
        self, maps: npt.NDArray[np.float32], size: Optional[Tuple[int, int]] = None
    ) -> npt.NDArray[np.float32]:
        """Segments (N, 5) of head maps computed elsewhere (onnxruntime on the ONNX
        export), float32 (M, H, W) or (1, M, H, W), quantized with the model's head
        scales and decoded as detect decodes one view, in the pixels of an image of
        size (height, width) (default: the frame). Not with verify=True."""
    @property
    def model_name(self) -> str: ...

def detect(
    image: npt.NDArray[np.uint8],
    model: ModelSource = None,
    tta: bool = False,
    verify: bool = False,
    threshold: float = 0.25,
    top_k: int = 300,
) -> npt.NDArray[np.float32]:
    """Detector(model, tta, verify, threshold, top_k).detect(image)."""

def frame(image: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """The 256x256 uint8 frame the engine sees for a gray or RGB image; the ONNX
    export's input is frame / 255 as [1, 1, 256, 256] float32."""

def draw(
    image: npt.NDArray[np.uint8],
    segments: npt.ArrayLike,
    color: Tuple[int, int, int] = (255, 40, 200),
    width: int = 2,
) -> npt.NDArray[np.uint8]:
    """The image as HxWx3 RGB with the (N, 4) or (N, 5) segments (any float dtype)
    drawn over it."""

def sap(
    gt: Union[npt.ArrayLike, Sequence[npt.ArrayLike]],
    pred: Union[npt.ArrayLike, Sequence[npt.ArrayLike]],
    size: Union[Tuple[int, int], Sequence[Tuple[int, int]]],
) -> dict:
    """Structural AP in percent ({"sAP5", "sAP10", "sAP15"}), L-CNN protocol in the
    128x128 space: gt (M, 4) and pred (N, 5) in image pixels, an array for one image or
    a list of arrays (one per image), with each image's (height, width)."""
