"""Volume → labelled grains (scikit-image), and the segment stage."""

from mbgen.segment.steps import SegmentResult, grain_table, match_labels, segment_volume

__all__ = ["SegmentResult", "grain_table", "match_labels", "segment_volume"]
