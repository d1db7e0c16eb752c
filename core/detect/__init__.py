"""Detection: anomaly maps from a local network, density / threshold / centroid localisation."""

from core.detect.localise import Localisation, Region, localise, sweep_thresholds
from core.detect.pipeline import (
    DetectionResult,
    LocalDetector,
    ScoreResult,
    detect,
    load_detector,
    propose_rail_mask,
)
from core.detect.tiling import TilingConfig

__all__ = [
    "DetectionResult",
    "LocalDetector",
    "Localisation",
    "Region",
    "ScoreResult",
    "TilingConfig",
    "detect",
    "load_detector",
    "localise",
    "propose_rail_mask",
    "sweep_thresholds",
]
