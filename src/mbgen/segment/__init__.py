"""Volume → labelled whole grains (scikit-image, PoreSpy) and its scores against true labels; the stage is mbgen.stages.segment."""

from mbgen.segment.score import segmentation_scores
from mbgen.segment.steps import SegmentResult, grain_table, match_labels, segment_volume

__all__ = ["SegmentResult", "grain_table", "match_labels", "segment_volume", "segmentation_scores"]
