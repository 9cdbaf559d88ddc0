"""On-board navigation: pose from tracked points (resection, relative orientation, bundle
adjustment)."""

from ilp.onboard.nav.bundle import AltimeterModel, BundleConfig, BundleResult, bundle_adjust
from ilp.onboard.nav.pose import (
    Pose,
    RelativeResult,
    ResectionResult,
    Triangulation,
    relative_orientation,
    resect,
    scale_from_altimeter,
    triangulate,
)
from ilp.onboard.nav.relative import NavStep, RelativeNavigator

__all__ = [
    "AltimeterModel",
    "BundleConfig",
    "BundleResult",
    "NavStep",
    "Pose",
    "RelativeNavigator",
    "RelativeResult",
    "ResectionResult",
    "Triangulation",
    "bundle_adjust",
    "relative_orientation",
    "resect",
    "scale_from_altimeter",
    "triangulate",
]
