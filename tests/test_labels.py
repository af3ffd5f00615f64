"""HTK label files: parsing, frame conversion, validation, round trip."""

import pytest

from mrhmm import LabelError, Segment, format_lab, read_lab
from mrhmm.io.labels import frame_labels, parse_lab, to_segments

FT = 1 / 30
U = round(FT * 1e7)  # 333333 units per frame


def test_frames_from_100ns_units(tmp_path):
    p = tmp_path / "a.lab"
    p.write_text(f"0 {10 * U} stay\n{10 * U} {25 * U} prep\n\n{25 * U} {30 * U} catch 0.5\n")
    segs = read_lab(p, FT, 30)
    assert segs == [Segment(0, 10, "stay"), Segment(10, 25, "prep"), Segment(25, 30, "catch")]
    assert frame_labels(segs, 31)[9:11] == ["stay", "prep"] and frame_labels(segs, 31)[30] is None


def test_round_trip():
    segs = [Segment(0, 3, "a"), Segment(3, 100, "b")]
    assert to_segments(parse_lab(format_lab(segs, FT)), FT, 100) == segs


@pytest.mark.parametrize(
    "text, match",
    [
        (f"0 {5 * U} a\n{4 * U} {9 * U} b\n", "overlaps"),
        (f"0 {5 * U} a\n{6 * U} {9 * U} b\n", "gap"),
        (f"{5 * U} {9 * U} b\n0 {5 * U} a\n", "overlaps"),
        (f"0 {50 * U} a\n", "past the motion"),
        ("0 0 a\n", "covers no frame"),
        ("0 x a\n", "whole numbers"),
        ("0 10\n", "expected 'start end name'"),
        ("\n\n", "no labels"),
        (f"0 {5 * U} zzz\n", "unknown primitive"),
    ],
)
def test_bad_labels_name_file_and_label(tmp_path, text, match):
    p = tmp_path / "bad.lab"
    p.write_text(text)
    with pytest.raises(LabelError, match=match) as info:
        read_lab(p, FT, 20, primitives={"a", "b"})
    assert "bad.lab" in str(info.value)


def test_a_last_label_one_frame_late_is_clipped_as_documented():
    """The docstring said so and the code refused it ("ends at frame 21, past the motion's 20 frames")."""
    segs = to_segments(parse_lab(f"0 {5 * U} a\n{5 * U} {21 * U} b\n"), FT, 20)
    assert segs[-1].end == 20
    with pytest.raises(LabelError, match="past the motion"):
        to_segments(parse_lab(f"0 {21 * U} a\n{21 * U} {22 * U} b\n"), FT, 20)  # only the last label's end, by one
