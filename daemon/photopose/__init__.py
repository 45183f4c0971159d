"""photopose: where the robot's end effector really is, from a camera and targets.

The C++ core lives in ``photopose._core``; this package re-exports its public API and adds
the command line, file formats, workflows and the daemon.
"""

from photopose._core import (  # noqa: F401
    DatumResult,
    Pose,
    control_frame,
    control_frame_fit,
    datum_transform,
    opk_from_rotation,
    rotation_from_opk,
)

__version__ = "0.1.0"
