"""Type stubs of the C++ core (photopose._core). Angles in degrees, lengths in mm."""

from typing import Optional, overload

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]

class Pose:
    """Rigid pose B_from_A: p_B = R @ p_A + t. `a @ b` is a after b."""

    R: Array
    t: Array
    @overload
    def __init__(self) -> None: ...
    @overload
    def __init__(self, R: npt.ArrayLike, t: npt.ArrayLike) -> None: ...
    @staticmethod
    def from_matrix(m: npt.ArrayLike, orthonormalize: bool = False, tol: float = 1e-9) -> "Pose": ...
    @staticmethod
    def from_opk(x: float, y: float, z: float, omega: float, phi: float, kappa: float) -> "Pose": ...
    @property
    def matrix(self) -> Array: ...
    def opk(self) -> Array: ...
    def inverse(self) -> "Pose": ...
    def __matmul__(self, other: "Pose") -> "Pose": ...
    @overload
    def apply(self, points: npt.ArrayLike) -> Array: ...
    @overload
    def apply(self, point: npt.ArrayLike) -> Array: ...

def rotation_from_opk(omega: float, phi: float, kappa: float) -> Array: ...
def opk_from_rotation(R: npt.ArrayLike) -> Array: ...

class DatumResult:
    pose: Pose
    scale: float
    residuals: Array
    @property
    def rms(self) -> float: ...
    @property
    def max(self) -> float: ...
    @property
    def spread_ratio(self) -> float: ...

def datum_transform(src: npt.ArrayLike, dst: npt.ArrayLike, scale: bool = False, weights: Optional[npt.ArrayLike] = None) -> DatumResult: ...
def control_frame(cp1: npt.ArrayLike, cp2: npt.ArrayLike, cp3: npt.ArrayLike) -> Pose: ...
def control_frame_fit(nominal: npt.ArrayLike, measured: npt.ArrayLike, weights: Optional[npt.ArrayLike] = None) -> DatumResult: ...

# --- detection (issue 3) ---

class DetectionSummary:
    components: int
    rejected_size: int
    rejected_edge: int
    rejected_shape: int
    ring_segments: int
    rings_unread: int
    targets: int
    coded: int
    noise_sigma: float
    background_median: float

class Detections:
    """Targets of one frame; row i of every array is target i."""

    ids: npt.NDArray[np.int64]
    xy: Array
    axes: Array
    angle_deg: Array
    area: Array
    peak: Array
    quality: Array
    background: Array
    coded: npt.NDArray[np.bool_]
    summary: DetectionSummary
    def __len__(self) -> int: ...

class Detector:
    """Reusable detector (keeps its buffers between frames)."""

    def __init__(self, bits: int = 14, **options: object) -> None: ...
    @property
    def bits(self) -> int: ...
    def detect(self, image: npt.NDArray[np.uint8] | npt.NDArray[np.uint16]) -> Detections: ...

def detect(image: npt.NDArray[np.uint8] | npt.NDArray[np.uint16], bits: int = 14, **options: object) -> Detections: ...
def valid_codes(bits: int = 14) -> list[int]: ...

# --- camera models and resection (issue 4) ---

# --- bundle adjustment (issue 5) ---

# --- drivers (issue 6) ---
