"""Splitting an over-long strip keeps every feature on the piece it belongs to."""
import numpy as np
import shapely

from pipeline.nesting import split_to_fit, synthetic_strip
from pipeline.toolpath import Part


def test_marks_of_a_split_strip_stay_inside_their_piece():
    strip = synthetic_strip("S1", quads=10, length=400.0)
    # end ticks like the strips stage puts at the glue lines: one near each end of the strip
    ends = [strip.outline[np.argmin(strip.outline[:, 0])], strip.outline[np.argmax(strip.outline[:, 0])]]
    ticks = [np.array([p, p + np.array([0.0, 2.0])]) * [0.98, 1] + [1.0, 0] for p in ends]
    strip = Part(strip.id, strip.outline, strip.holes, strip.score, strip.labels,
                 {**strip.meta, "marks": ticks})
    pieces = split_to_fit(strip, 250.0, 250.0, rotations=[0.0])
    assert len(pieces) >= 2
    for piece in pieces:
        poly = shapely.Polygon(piece.outline).buffer(1e-6)
        for line in list(piece.score) + list(piece.meta.get("marks", [])):
            assert poly.contains(shapely.LineString(line)), piece.id
