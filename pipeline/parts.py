"""Strip pieces -> `toolpath.Part`s for nesting and cutting, with what assembly needs on them.

Units: mm; the part frame is the piece's own (long axis along x, box from the origin), y up,
angles in degrees counter-clockwise, as in `pipeline.toolpath`.

Which face is up. Every part is laid out with its *back* up: the labels (drawn by the pen or
scored by the blade on the face that faces the tool) end up on the hidden face, and the
visible face of the finished object stays clean:

- two_layer: the outer (visible) layer is seen from the inside (mirrored: x -> -x), its back
  is glued onto the inner layer; the inner layer is seen from the outside (not mirrored), its
  back is glued under the outer one. Glued faces therefore carry matching labels.
- woven: every strip is seen from the inside (mirrored): the outside of the object is clean.

What a part carries (all `Label`s lie inside their quad, about 3 mm high, shrunk to fit down to
1.5 mm, along the strip):

- every quad: "X3.7" (strip X3, quad 7 along it; max strips are X, min strips N), and below it
  the quad of the other family at the same patch: "on N5.2" (two_layer: glued to it) or
  "over N5.2" / "under N5.2" (woven: this strip passes over / under N5 here, alternating);
- the first quad of the part also "back" (this face is hidden; the visible side faces down);
- at each free end that continues elsewhere, along that edge: "to X3.16" (a closed strip's
  cut, a split for self-overlap or a junction where another strip ends on this one);
- marks (meta["marks"], drawn on the score layer): short ticks 2 mm long at both ends of
  every glue line inside the part (where the strip of the other family has its edges);
- meta["split_candidates"]: the straight chords of those glue lines (woven: the middles of the
  elongation bands), where nesting may cut an over-long part again.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .strips import StripPiece
from .toolpath import Label, Part


@dataclass(frozen=True)
class LabelStyle:
    """Label sizes and clearances in mm."""
    height_mm: float = 3.0
    min_height_mm: float = 1.5
    side_height_mm: float = 2.0
    side_min_height_mm: float = 1.2
    margin_mm: float = 0.8           # from a quad's outline to a label's box
    line_pitch: float = 1.45         # line spacing in label heights
    shrink: float = 0.85             # one step of shrinking
    tick_mm: float = 2.0             # glue-line ticks


STYLE = LabelStyle()


def text_width(text: str, height_mm: float) -> float:
    """Approximate width in mm of single-stroke text (machines/font.py: glyphs about 4 units
    wide, 1.5 apart, capital height 6); an upper estimate for the narrow glyphs."""
    units = sum(1.0 if ch in ".,:;'!|" else 3.0 if ch == " " else 4.0 for ch in text)
    return (units + 1.5 * max(len(text) - 1, 0)) * height_mm / 6.0


def _upright(angle_deg: float) -> float:
    a = (angle_deg + 180.0) % 360.0 - 180.0
    if a > 90.0:
        a -= 180.0
    elif a <= -90.0:
        a += 180.0
    return a


def _box(label: Label):
    import shapely
    w, h = text_width(label.text, label.height_mm), label.height_mm
    a = np.radians(label.angle_deg)
    u, v = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
    c = np.array([label.x, label.y])
    pts = [c + sx * w / 2 * u + sy * h / 2 * v for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    return shapely.Polygon(pts)


def _stack(region, anchor: np.ndarray, angle_deg: float, texts: Sequence[str],
           style: LabelStyle) -> tuple[list[Label], bool]:
    """Lines of text centred on `anchor`, first line on top, at the largest height at which
    they fit in `region` (a prepared shapely polygon); the last lines are dropped when even
    the smallest height does not fit. Returns (labels, whether all of them fit); no labels
    when not even the first line fits."""
    a = np.radians(angle_deg)
    up = np.array([-np.sin(a), np.cos(a)])
    texts = list(texts)
    while texts:
        h = style.height_mm
        while h >= style.min_height_mm - 1e-9:
            m = len(texts)
            labels = [Label(t, *(anchor + ((m - 1) / 2 - k) * style.line_pitch * h * up), h, angle_deg)
                      for k, t in enumerate(texts)]
            if all(region.contains(_box(lb)) for lb in labels):
                return labels, True
            h *= style.shrink
        texts = texts[:-1]
    return [], False


def _best_stack(region, anchors: Sequence[np.ndarray], angle_deg: float, texts: Sequence[str],
                style: LabelStyle) -> list[Label]:
    """`_stack` at each anchor in turn, along the strip and across it; the one with more lines,
    then larger text. Every label returned lies inside `region`: a quad too small for even its
    number at the smallest height gets none (the caller warns), rather than a label the cutter
    would run off the part."""
    best, key = [], None
    for anchor in anchors:
        for angle in (angle_deg, _upright(angle_deg + 90.0)):
            labels, fits = _stack(region, anchor, angle, texts, style)
            k = (fits, len(labels), labels[0].height_mm if labels else 0.0)
            if key is None or k > key:
                best, key = labels, k
            if fits and len(labels) == len(texts) and labels[0].height_mm >= style.height_mm - 1e-9:
                return best
        if best:
            return best
    return best


def _side_label(poly, line: np.ndarray, text: str, style: LabelStyle) -> Label | None:
    """A label along a free end (`line`, (m, 2)) just inside the quad `poly`, or None."""
    import shapely
    region = poly.buffer(-0.5 * style.margin_mm)
    shapely.prepare(region)
    mid, chord = _midpoint(line)
    centre = np.asarray(poly.representative_point().coords[0])
    inward = np.array([-chord[1], chord[0]])
    if inward @ (centre - mid) < 0:
        inward = -inward
    angle = _upright(float(np.degrees(np.arctan2(chord[1], chord[0]))))
    h = style.side_height_mm
    while h >= style.side_min_height_mm - 1e-9:
        for depth in (0.3, 1.0, 2.0):
            lb = Label(text, *(mid + inward * (h / 2 + style.margin_mm + depth)), h, angle)
            if region.contains(_box(lb)):
                return lb
        h *= style.shrink
    return None


def _midpoint(line: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Point at half the arc length of a polyline and the unit chord direction."""
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    half = s[-1] / 2
    k = int(np.clip(np.searchsorted(s, half) - 1, 0, len(seg) - 1))
    t = (half - s[k]) / seg[k] if seg[k] > 0 else 0.0
    d = line[-1] - line[0]
    return line[k] + t * (line[k + 1] - line[k]), d / (np.linalg.norm(d) or 1.0)


def ticks(line: np.ndarray, length: float) -> list[np.ndarray]:
    """Two short polylines running `length` mm along `line` from each of its ends."""
    out = []
    for pts in (line, line[::-1]):
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        L = min(length, 0.25 * s[-1])
        if L <= 0:
            continue
        k = int(np.searchsorted(s, L))
        head = pts[:k]
        t = (L - s[k - 1]) / seg[k - 1] if seg[k - 1] > 0 else 0.0
        end = pts[k - 1] + t * (pts[k] - pts[k - 1])
        out.append(np.vstack([head, end]))
    return out


@dataclass(frozen=True)
class PieceText:
    """What the labels of a piece say, from the whole model: per quad position its partner
    line ("on N5.2", "over N5.2", ...), and per free side the text across it ("to X3.16")."""
    partner: tuple[str | None, ...]
    across: tuple[str | None, ...]


def piece_part(piece: StripPiece, text: PieceText, *, mirrored: bool, meta: dict,
               style: LabelStyle = STYLE, warnings: list[str] | None = None) -> Part:
    """One `Part` from a strip piece (see the module docstring)."""
    import shapely
    from shapely.ops import polylabel

    flip = np.array([-1.0, 1.0]) if mirrored else np.array([1.0, 1.0])
    width = float(np.ptp(piece.outline[:, 0]))
    shift = np.array([width, 0.0]) if mirrored else np.zeros(2)
    lo = piece.outline.min(0)

    def tf(p: np.ndarray) -> np.ndarray:
        return (np.asarray(p, float) - lo) * flip + shift

    def tv(v: np.ndarray) -> np.ndarray:
        return np.asarray(v, float) * flip

    labels: list[Label] = []
    for j, q in enumerate(piece.quads):
        poly = shapely.Polygon(tf(q.outline))
        if not poly.is_valid:
            poly = shapely.make_valid(poly).buffer(0)
        poly = poly.simplify(0.05)
        # first the short labels along free ends, then the quad's lines in the room left
        taken = []
        for f, across in zip(piece.free, text.across):
            if f.position != j or not across:
                continue
            lb = _side_label(poly, tf(f.points), f"to {across}", style)
            if lb is None:
                if warnings is not None:
                    warnings.append(f"{piece.id}.{q.number}: no room for the label 'to {across}'")
                continue
            labels.append(lb)
            taken.append(_box(lb).buffer(0.3))
        region = poly.buffer(-style.margin_mm)
        if taken:
            region = region.difference(shapely.unary_union(taken))
        if region.is_empty:
            region = poly
        if region.geom_type != "Polygon":
            region = max(getattr(region, "geoms", [region]), key=lambda g: g.area)
        # the centroid keeps stacked lines in the middle of a long quad; polylabel where the
        # centroid falls outside (a concave quad)
        # centroid falls outside (a concave quad), and also where nothing fits at the centroid
        centroid = region.centroid
        pole = np.asarray(polylabel(region, tolerance=0.25).coords[0])
        anchors = [np.asarray(centroid.coords[0]), pole] if region.contains(centroid) else [pole]
        shapely.prepare(region)
        d = tv(q.direction)
        angle = _upright(float(np.degrees(np.arctan2(d[1], d[0]))))
        texts = [f"{piece.strip}.{q.number}"]
        if text.partner[j]:
            texts.append(text.partner[j])
        if j == 0:
            texts.append("back")
        stack = _best_stack(region, anchors, angle, texts, style)
        if len(stack) < len(texts) and warnings is not None:
            warnings.append(f"{piece.id}.{q.number}: room for {len(stack)} of {len(texts)} label lines")
        labels += stack
    marks = [t for j in piece.joints for t in ticks(tf(j), style.tick_mm)]
    meta = dict(meta)
    meta["marks"] = list(meta.get("marks", [])) + marks
    meta["split_candidates"] = [tf(s) for s in piece.splits]
    meta["mirrored"] = bool(mirrored)
    holes = tuple(tf(h) for h in piece.holes)
    return Part(piece.id, tf(piece.outline), holes, (), tuple(labels), meta)

