"""photopose: where the robot's end effector really is, from a camera and targets.

The C++ core lives in ``photopose._core``; this package re-exports its public API and adds
the command line, file formats, workflows and the daemon.
"""

# Each area exports its public names in its own block, so parallel changes merge cleanly.

# geometry (issue 2)
from photopose._core import (  # noqa: F401
    DatumResult,
    Pose,
    control_frame,
    control_frame_fit,
    datum_transform,
    opk_from_rotation,
    rotation_from_opk,
)

# detection (issue 3)
from photopose._core import (  # noqa: F401
    DetectionSummary,
    Detections,
    Detector,
    detect,
    valid_codes,
)

# camera models and resection (issue 4)
from photopose._core import (  # noqa: F401, E402
    Camera,
    CameraConversion,
    Resection,
    ResectionOptions,
    ResectionSummary,
    refine_pose,
)
from photopose.camera import camera_from_dict, read_camera, write_camera  # noqa: F401, E402
from photopose.resection import resect  # noqa: F401, E402

# survey, hand-eye, end pose, correction (issue 5)
from photopose._core import (  # noqa: F401
    BundleOptions,
    BundleResult,
    BundleSummary,
    bundle_adjust,
    bundle_project,
)

# drivers (issue 6)
from photopose.drivers.camera import CameraError, Frame, FrameSource, open_source  # noqa: F401,E402

# daemon (issue 7)

__version__ = "0.1.0"
