"""Camera and track geometry: projection, ground rays, centre lines, rails and rail masks."""

from core.geometry.camera import Camera
from core.geometry.track import Segment, Track, project_rail_pair, rail_mask

__all__ = ["Camera", "Segment", "Track", "project_rail_pair", "rail_mask"]
