"""Type stubs of the C++ core (photopose._core). Angles in degrees, lengths in mm."""

from typing import Any, ClassVar, Optional, overload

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
    rejected_context: int
    ring_segments: int
    rings_unread: int
    codes_unlisted: int
    targets: int
    coded: int
    noise_sigma: float
    background_median: float
    occluder_level_dn: float
    sticker_ground_dn: float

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

class CameraConversion:
    camera: "Camera"
    rms_px: float
    max_px: float
    @property
    def n_samples(self) -> int: ...
    @property
    def iterations(self) -> int: ...
    @property
    def exact(self) -> bool: ...

class Camera:
    """Camera model "opencv" or "australis" (SPEC.md section 2, docs/camera-models.md)."""

    def __init__(self, model: str, width: int, height: int, params: dict[str, float]) -> None: ...
    @staticmethod
    def from_dict(data: dict) -> "Camera": ...  # photopose.camera.camera_from_dict (InputError)
    def to_dict(self) -> dict: ...
    def to_opencv(self) -> "Camera": ...
    def to_australis(self, pixel_size_mm: Optional[float] = None) -> "Camera": ...
    @property
    def model(self) -> str: ...
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...
    @property
    def params(self) -> dict[str, float]: ...
    @property
    def parameter_names(self) -> list[str]: ...
    @property
    def intrinsic_names(self) -> list[str]: ...
    @property
    def focal_px(self) -> float: ...
    @property
    def fold_r2(self) -> float: ...
    def project(self, points_P: npt.ArrayLike) -> Array: ...
    def project_jacobian(self, point_P: npt.ArrayLike) -> Optional[tuple[Array, Array, Array]]: ...
    def distort(self, normalized: npt.ArrayLike) -> Array: ...
    def undistort(self, pixels: npt.ArrayLike) -> Array: ...
    def convert(self, model: str, pixel_size_mm: float = 0.00345, grid_x: int = 49, grid_y: int = 41) -> CameraConversion: ...

class ResectionOptions:
    min_points: int
    max_rms_px: float
    outlier_threshold_px: float
    min_inlier_fraction: float
    ransac_max_iterations: int
    ransac_confidence: float
    ransac_seed: int
    match_plain: bool
    min_coded_with_prior: int
    plain_gate_px: float
    plain_ambiguity_ratio: float
    ambiguity_rms_ratio: float
    max_condition: float
    min_line_ratio: float
    min_coverage: float
    max_sigma_mm: float
    max_sigma_deg: float
    min_sigma_px: float
    max_iterations: int
    def __init__(self) -> None: ...
    def check(self) -> None: ...

class ResectionSummary:
    init: str
    n_id_matches: int
    n_plain_matches: int
    n_unknown_ids: int
    n_beyond_fold: int
    duplicate_ids: list[int]
    ransac_iterations: int
    lm_iterations: int
    condition: float
    line_ratio: float
    coverage: float
    second_minimum_rms_px: float

class Resection:
    ok: bool
    reason: str
    estimate: Pose
    rms_px: float
    n_points: int
    used_ids: list[int]
    outliers: list[int]
    residuals_px: Array
    covariance: Array
    summary: ResectionSummary
    @property
    def pose(self) -> Optional[Pose]: ...
    @property
    def sigma(self) -> Array: ...
    def __bool__(self) -> bool: ...

def refine_pose(camera: Camera, world: npt.ArrayLike, xy: npt.ArrayLike, start: Pose, max_iterations: int = 50) -> tuple[Pose, float, int, bool]: ...

# --- bundle adjustment (issue 5) ---

class BundleOptions:
    sigma_px: float
    loss: str  # "huber" | "cauchy" | "none"
    loss_scale_px: float
    self_calibrate: bool
    calibrate_focal: bool
    calibrate_principal_point: bool
    calibrate_radial: bool
    calibrate_decentring: bool
    equal_focal: bool
    reject_k: float
    reject_min_px: float
    max_reject_rounds: int
    min_rays_per_point: int
    solver: str  # "sparse_schur" | "iterative_schur" | "dense_schur"
    max_iterations: int
    function_tolerance: float
    parameter_tolerance: float
    num_threads: int
    compute_covariance: bool
    max_covariance_unknowns: int
    max_intrinsic_effect: float
    def __init__(self, **options: object) -> None: ...
    def check(self) -> None: ...

class BundleSummary:
    converged: bool
    message: str
    n_images: int
    n_points: int
    n_observations: int
    n_rejected: int
    n_rounds: int
    n_iterations: int
    rms_px: float
    sigma0_px: float
    initial_rms_px: float
    time_s: float
    free_network: bool
    max_correlation_with_pose: Array
    intrinsic_effect: Array
    warnings: list[str]

class BundleResult:
    world_from_camera: list[Pose]
    points: Array
    point_sigma: Array
    point_covariance: Array
    intrinsics: Array
    intrinsic_sigma: Array
    intrinsic_correlation: Array
    residuals: Array
    inlier: list[bool]
    image_rms: Array
    point_rays: npt.NDArray[np.int32]
    point_valid: list[bool]
    control_residuals: Array
    summary: BundleSummary

def bundle_adjust(
    world_from_camera: list[Pose],
    points: npt.ArrayLike,
    intrinsics: npt.ArrayLike,
    obs_image: npt.ArrayLike,
    obs_point: npt.ArrayLike,
    obs_xy: npt.ArrayLike,
    control_point: Optional[npt.ArrayLike] = None,
    control_xyz: Optional[npt.ArrayLike] = None,
    control_sigma: Optional[npt.ArrayLike] = None,
    **options: object,
) -> BundleResult: ...
def bundle_project(intrinsics: npt.ArrayLike, world_from_camera: Pose, points: npt.ArrayLike) -> Array: ...

# --- drivers (issue 6) ---
# Modbus (drivers/modbus, used through photopose.drivers.modbus)
MODBUS_MAX_READ: int
MODBUS_MAX_WRITE: int

class ModbusLinkError(OSError): ...

def modbus_error_text(errnum: int) -> str: ...
def modbus_is_exception_reply(errnum: int) -> bool: ...

class ModbusLink:
    def __init__(self, host: str, port: int = 502, unit: int = 1, timeout_s: float = 1.0) -> None: ...
    def connect(self) -> None: ...
    def close(self) -> None: ...
    @property
    def connected(self) -> bool: ...
    def read_holding(self, address: int, count: int) -> list[int]: ...
    def write_holding(self, address: int, values: list[int]) -> None: ...

class ModbusServerCore:
    def __init__(self, host: str = "127.0.0.1", port: int = 502, registers: int = 1000, max_clients: int = 4) -> None: ...
    def start(self) -> None: ...
    def stop(self) -> None: ...
    @property
    def running(self) -> bool: ...
    @property
    def port(self) -> int: ...
    @property
    def requests(self) -> int: ...
    @property
    def clients(self) -> int: ...
    def read(self, address: int, count: int) -> list[int]: ...
    def write(self, address: int, values: list[int]) -> None: ...

# GigE Vision camera (drivers/aravis, used through photopose.drivers.camera / .aravis)
class AravisLinkError(RuntimeError): ...

class AravisFrame:
    @property
    def status(self) -> str: ...  # "ok", "timeout", "incomplete", "aborted"
    frame_id: int
    timestamp_ns: int
    device_timestamp_ns: int
    handed_ns: int
    @property
    def image(self) -> Optional[np.ndarray]: ...  # views the pool buffer, no copy

class AravisCamera:
    defaults: ClassVar[dict[str, Any]]  # every setting's default (Options in drivers/aravis/options.h)
    def __init__(self, *, address: str, serial: str, discovery_addresses: list[str], discovery_interface: str,
                 discovery_timeout_s: float, interface_address: str, pixel_format: str, exposure_us: Optional[float],
                 gain: Optional[float], frame_rate_hz: Optional[float], roi: Optional[list[int]], packet_size: int,
                 trigger: str, trigger_line: str, trigger_edge: str, n_buffers: int, reconnect_min_s: float,
                 reconnect_max_s: float, link_timeout_s: float, heartbeat_timeout_ms: int) -> None: ...
    def open(self) -> None: ...
    def close(self) -> None: ...
    def grab(self, timeout_s: float) -> AravisFrame: ...
    def stats(self) -> dict[str, int]: ...
    def info(self) -> dict: ...
    @property
    def connected(self) -> bool: ...
    @property
    def address(self) -> str: ...  # in use; found by discovery when opened by serial
