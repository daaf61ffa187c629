"""Volume → labelled grains (scikit-image); the stage is mbgen.stages.segment."""

from mbgen.segment.steps import SegmentResult, grain_table, match_labels, segment_volume

__all__ = ["SegmentResult", "grain_table", "match_labels", "segment_volume"]
