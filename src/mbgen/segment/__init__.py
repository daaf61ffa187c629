"""Volume → labelled whole grains (scikit-image, PoreSpy), its scores against true labels, and the segment stage."""

from mbgen.segment.score import segmentation_scores
from mbgen.segment.steps import SegmentResult, grain_table, match_labels, segment_volume

__all__ = ["SegmentResult", "grain_table", "match_labels", "segment_volume", "segmentation_scores"]
