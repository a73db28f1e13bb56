"""The tracker's options: the loop's own fields and one documented, validated sub-config per part."""

from __future__ import annotations

from dataclasses import dataclass, field

from handtrack.filter.hand_filter import HandFilterConfig
from handtrack.tracking.association import AssociationConfig
from handtrack.tracking.carry import CarryConfig
from handtrack.tracking.clutter import ClutterConfig
from handtrack.tracking.divergence import DivergenceConfig
from handtrack.tracking.joint_noise import JointNoiseConfig
from handtrack.tracking.links import LinkConfig
from handtrack.tracking.missed_markers import MissedMarkerConfig
from handtrack.tracking.recovery import RecoveryConfig
from handtrack.tracking.search_region import SearchRegionConfig
from handtrack.tracking.surface_term import SurfaceTermConfig
from handtrack.tracking.validation import require_at_least, require_fraction, require_positive

__all__ = ["TrackerConfig"]


@dataclass(frozen=True)
class TrackerConfig:
    """Options of the tracking loop: the filter's (``filter``), the association's, one sub-config
    per part (docs/tracker.md#configuration) and the loop's own: nominal ``fps``, gaps longer than
    ``max_dt_s`` predicted as that long, ``min_associated`` markers for a correction, corrections
    with NIS/dof above ``reject_nis_ratio`` undone, the wrist velocity decays by
    ``predicted_velocity_decay`` per frame without markers, ``keep_history`` for the smoother."""

    filter: HandFilterConfig = field(default_factory=HandFilterConfig)
    association: AssociationConfig = field(default_factory=AssociationConfig)
    fps: float = 30.0
    max_dt_s: float = 0.5
    min_associated: int = 3
    reject_nis_ratio: float = 15.0
    predicted_velocity_decay: float = 0.5
    keep_history: bool = False
    divergence: DivergenceConfig = field(default_factory=DivergenceConfig)
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    clutter: ClutterConfig = field(default_factory=ClutterConfig)
    links: LinkConfig = field(default_factory=LinkConfig)
    joint_noise: JointNoiseConfig = field(default_factory=JointNoiseConfig)
    carry: CarryConfig = field(default_factory=CarryConfig)
    search: SearchRegionConfig = field(default_factory=SearchRegionConfig)
    surface: SurfaceTermConfig = field(default_factory=SurfaceTermConfig)
    missed_markers: MissedMarkerConfig = field(default_factory=lambda: MissedMarkerConfig(enabled=False))

    def __post_init__(self) -> None:
        require_positive(self, "fps", "max_dt_s", "reject_nis_ratio")
        require_at_least(self, "min_associated", 1)
        require_fraction(self, "predicted_velocity_decay")
