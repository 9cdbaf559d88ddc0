"""On-board navigation: pose from tracked points (resection, relative orientation, bundle
adjustment) and absolute fixes of the DEM on an orbital reference."""

from ilp.onboard.nav.absolute import LocateConfig, LocateResult, locate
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
    "LocateConfig",
    "LocateResult",
    "NavStep",
    "Pose",
    "RelativeNavigator",
    "RelativeResult",
    "ResectionResult",
    "Triangulation",
    "bundle_adjust",
    "locate",
    "relative_orientation",
    "resect",
    "scale_from_altimeter",
    "triangulate",
]
