"""Tests of marker sets: the shipped sets, the TOML round trip, validation errors, the API."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from opticap.errors import MarkerSetError, OpticapError
from opticap.model.markerset import (
    BUILTIN_MARKERSETS,
    SEED10_FROM_CMU41,
    MarkerSet,
    builtin_markerset,
    load_markerset,
    markerset,
    parse_markerset,
)

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
BTS_VENDOR3D = SHARED / "bts-gait9-7cam-ir" / "vendor3d.npz"

CMU41 = (
    "LFHD RFHD LBHD RBHD C7 T10 CLAV STRN RBAC LSHO LUPA LELB LFRM LWRA LWRB LFIN RSHO RUPA RELB "
    "RFRM RWRA RWRB RFIN LFWT RFWT LBWT RBWT LTHI LKNE LSHN LANK LHEE LTOE LMT5 RTHI RKNE RSHN "
    "RANK RHEE RTOE RMT5"
).split()
PIG_FULL = (
    "LFHD RFHD LBHD RBHD C7 T10 CLAV STRN RBAK LSHO LUPA LELB LFRM LWRA LWRB LFIN RSHO RUPA RELB "
    "RFRM RWRA RWRB RFIN LASI RASI LPSI RPSI LTHI LKNE LTIB LANK LHEE LTOE RTHI RKNE RTIB RANK "
    "RHEE RTOE"
).split()
PIG_LOWER = (
    "LASI RASI LPSI RPSI LTHI LKNE LTIB LANK LHEE LTOE RTHI RKNE RTIB RANK RHEE RTOE".split()
)
SEED10 = "head chest l_shoulder r_shoulder l_elbow r_elbow l_wrist r_wrist l_hip r_hip".split()

TINY = """
[markerset]
name = "tiny"
units = "mm"
pairs = [["LA", "RA"]]

[reference]
LA = [0.0, 100.0, 1000.0]
RA = [0.0, -100.0, 1000.0]
C = [50.0, 0.0, 1200.0]
D = [0.0, 0.0, 800.0]
E = [0.0, 0.0, 500.0]

[[segments]]
name = "top"
markers = ["LA", "RA", "C"]

[[segments]]
name = "low"
markers = ["D", "LA", "E"]
rigid = false

[[joints]]
name = "waist"
parent = "low"
child = "top"
"""


def tiny() -> MarkerSet:
    return parse_markerset(TINY, "tiny.toml")


# ---------------------------------------------------------------------------- shipped sets


@pytest.mark.parametrize(
    ("name", "names"),
    [("cmu41", CMU41), ("pig_full", PIG_FULL), ("pig_lower", PIG_LOWER), ("seed10", SEED10)],
)
def test_builtin_names(name: str, names: list[str]) -> None:
    ms = builtin_markerset(name)
    assert ms.name == name
    assert ms.markers == tuple(names)
    assert ms.source == f"builtin:{name}"
    assert ms.reference_m.shape == (len(names), 3)


def test_builtin_counts() -> None:
    counts = {n: len(builtin_markerset(n).markers) for n in BUILTIN_MARKERSETS}
    assert counts == {"seed10": 10, "cmu41": 41, "pig_lower": 16, "pig_full": 39, "davis": 24}


def test_davis_names_are_the_vendors_labels() -> None:
    ms = builtin_markerset("davis")
    if not BTS_VENDOR3D.exists():
        pytest.skip(f"{BTS_VENDOR3D} not found")
    labels = [str(x) for x in np.load(BTS_VENDOR3D)["labels"] if not str(x).startswith("Mk")]
    assert list(ms.markers) == labels
    assert all(ms.mirror(m) == "l" + m[1:] for m in ms.markers if m.startswith("r "))


@pytest.mark.parametrize("name", BUILTIN_MARKERSETS)
def test_builtin_pairs_mirror_and_frame(name: str) -> None:
    ms = builtin_markerset(name)
    ref = ms.reference_m
    assert ms.pairs
    for left, right in ms.pairs:
        pl, pr = ref[ms.index(left)], ref[ms.index(right)]
        assert pl[1] > 0 > pr[1], (left, right)  # y is the subject's left
        np.testing.assert_allclose(pl * [1, -1, 1], pr, atol=0.03)
        assert ms.mirror(left) == right and ms.mirror(right) == left
    # z up, floor at 0: every marker above the floor, nothing taller than a person.
    assert ref[:, 2].min() > 0.0 and ref[:, 2].max() < 2.0
    # Origin between the feet.
    assert abs(ref[:, 1].mean()) < 0.05
    # Every segment has >= 2 known markers; joints name known segments.
    names = {s.name for s in ms.segments}
    for joint in ms.joints:
        assert {joint.parent, joint.child} <= names


@pytest.mark.parametrize("name", ["cmu41", "pig_full", "davis"])
def test_builtin_body_plausible(name: str) -> None:
    ms = builtin_markerset(name)
    ref = ms.reference_m
    head = [m for m in ms.markers if "FHD" in m or "head" in m]
    chest_or_c7 = ms.index("C7" if "C7" in ms.markers else "c7")
    assert all(ref[ms.index(h), 2] > ref[chest_or_c7, 2] + 0.1 for h in head)
    # Rigid segments are body-sized: 5 cm to 60 cm between their markers.
    d = ms.reference_distances_m()
    for seg in ms.segments:
        idx = [ms.index(m) for m in seg.markers]
        sub = d[np.ix_(idx, idx)][np.triu_indices(len(idx), k=1)]
        assert sub.min() > 0.04 and sub.max() < 0.6, seg.name


def test_cmu41_arms_hang_down() -> None:
    ms = builtin_markerset("cmu41")
    ref = ms.reference_m
    for side in "LR":
        sho, elb, wri = (ref[ms.index(side + m)] for m in ("SHO", "ELB", "WRA"))
        assert sho[2] - 0.25 > elb[2] > wri[2] + 0.15
        # Hands by the sides, 10-15 degrees out: wrists within 15 cm outside the shoulders.
        assert 0.0 < abs(wri[1]) - abs(sho[1]) < 0.15
    # Forward is +x: sternum in front of T10.
    assert ref[ms.index("STRN"), 0] > ref[ms.index("T10"), 0] + 0.1


def test_seed10_is_cmu41_means() -> None:
    seed, cmu = builtin_markerset("seed10"), builtin_markerset("cmu41")
    assert set(SEED10_FROM_CMU41) == set(seed.markers)
    for name, parts in SEED10_FROM_CMU41.items():
        mean = np.mean([cmu.reference_m[cmu.index(p)] for p in parts], axis=0)
        np.testing.assert_allclose(seed.reference_m[seed.index(name)], mean, atol=1e-4)


def test_pig_is_derived_from_cmu41() -> None:
    pig, cmu = builtin_markerset("pig_full"), builtin_markerset("cmu41")
    renamed = {"LASI": "LFWT", "RASI": "RFWT", "LPSI": "LBWT", "RPSI": "RBWT"}
    renamed |= {"LTIB": "LSHN", "RTIB": "RSHN", "RBAK": "RBAC"}
    for m in pig.markers:
        c = renamed.get(m, m)
        np.testing.assert_allclose(pig.reference_m[pig.index(m)], cmu.reference_m[cmu.index(c)])
    lower = builtin_markerset("pig_lower")
    for m in lower.markers:
        np.testing.assert_array_equal(
            lower.reference_m[lower.index(m)], pig.reference_m[pig.index(m)]
        )


def test_builtin_reference_readonly_and_cached() -> None:
    ms = markerset("cmu41")
    assert ms is builtin_markerset("cmu41")
    with pytest.raises(ValueError):
        ms.reference_m[0, 0] = 1.0


def test_unknown_builtin_lists_names() -> None:
    with pytest.raises(MarkerSetError, match=r"cmu41.*davis"):
        builtin_markerset("vicon99")
    with pytest.raises(MarkerSetError, match="neither a builtin"):
        markerset("vicon99")


# ---------------------------------------------------------------------------- round trip


@pytest.mark.parametrize("name", BUILTIN_MARKERSETS)
def test_to_toml_round_trip(name: str) -> None:
    ms = builtin_markerset(name)
    back = parse_markerset(ms.to_toml(), "copy.toml")
    assert back.source == "copy.toml"
    assert (back.name, back.description, back.markers) == (ms.name, ms.description, ms.markers)
    np.testing.assert_allclose(back.reference_m, ms.reference_m, rtol=0, atol=1e-12)
    assert back.pairs == ms.pairs
    assert back.tolerance_m == pytest.approx(ms.tolerance_m)
    assert [(s.name, s.markers, s.rigid) for s in back.segments] == [
        (s.name, s.markers, s.rigid) for s in ms.segments
    ]
    assert [(j.name, j.parent, j.child) for j in back.joints] == [
        (j.name, j.parent, j.child) for j in ms.joints
    ]


def test_round_trip_with_positions_and_file(tmp_path: Path) -> None:
    text = TINY.replace(
        'markers = ["LA", "RA", "C"]',
        'markers = ["LA", "RA", "C"]\n'
        "positions = { LA = [0.0, 0.1, 0.0], RA = [0.0, -0.1, 0.0], C = [0.05, 0.0, 0.2] }",
    ).replace('units = "mm"', 'units = "mm"\ntolerance_mm = 1.0')
    # Positions are in the file's units (mm): the segment frame is scaled like the reference.
    text = text.replace("[0.0, 0.1, 0.0]", "[0.0, 100.0, 0.0]").replace(
        "[0.0, -0.1, 0.0]", "[0.0, -100.0, 0.0]"
    )
    text = text.replace("[0.05, 0.0, 0.2]", "[50.0, 0.0, 200.0]")
    ms = parse_markerset(text, "t.toml")
    top = ms.segments[0]
    assert top.positions_m is not None
    np.testing.assert_allclose(top.positions_m[2], [0.05, 0.0, 0.2])
    assert ms.tolerance_m == pytest.approx(1e-3)
    path = tmp_path / "tiny.toml"
    path.write_text(ms.to_toml())
    back = markerset(path)
    assert back.source == str(path)
    assert back.segments[0].positions_m is not None
    np.testing.assert_allclose(back.segments[0].positions_m, top.positions_m, atol=1e-12)
    assert markerset(str(path)).markers == ms.markers
    assert load_markerset(path).tolerance_m == pytest.approx(1e-3)


def test_units_m() -> None:
    text = TINY.replace('units = "mm"', 'units = "m"')
    ms = parse_markerset(text, "m.toml")
    np.testing.assert_allclose(ms.reference_m[0], [0.0, 100.0, 1000.0])


# ---------------------------------------------------------------------------- API on a tiny set


def test_tiny_api() -> None:
    ms = tiny()
    assert ms.markers == ("LA", "RA", "C", "D", "E")
    assert ms.index("C") == 2
    assert ms.mirror("LA") == "RA" and ms.mirror("C") is None
    assert [s.name for s in ms.segments_of("LA")] == ["top", "low"]
    assert ms.segments_of("E")[0].rigid is False
    assert ms.segments[0].rigid is True  # default
    assert ms.tolerance_m == pytest.approx(0.005)  # default 5 mm
    assert ms.description == ""
    pairs = ms.segment_pairs()
    assert pairs.dtype == np.intp and pairs.shape == (6, 2)
    # top: LA RA C -> (0,1) (0,2) (1,2); low: D LA E -> (0,3) (0,4) (3,4)
    assert pairs.tolist() == [[0, 1], [0, 2], [0, 3], [0, 4], [1, 2], [3, 4]]
    assert ms.segment_pairs(rigid=True).tolist() == [[0, 1], [0, 2], [1, 2]]  # top
    assert ms.segment_pairs(rigid=False).tolist() == [[0, 3], [0, 4], [3, 4]]  # low
    d = ms.reference_distances_m()
    assert d.shape == (5, 5)
    assert d[0, 1] == pytest.approx(0.2) and d[3, 4] == pytest.approx(0.3)
    np.testing.assert_array_equal(d, d.T)
    with pytest.raises(MarkerSetError, match=r"tiny\.toml.*'Q'.*'tiny'"):
        ms.index("Q")


def test_segment_pairs_empty() -> None:
    text = TINY.split("[[segments]]")[0]
    ms = parse_markerset(text, "noseg.toml")
    assert ms.segment_pairs().shape == (0, 2)
    assert ms.segments == () and ms.joints == ()


# ---------------------------------------------------------------------------- validation


def _err(text: str, source: str = "bad.toml") -> str:
    with pytest.raises(MarkerSetError) as info:
        parse_markerset(text, source)
    message = str(info.value)
    assert message.startswith(f"{source}: "), message
    assert "\n" not in message
    assert isinstance(info.value, OpticapError)
    return message


def test_error_not_toml() -> None:
    assert "not valid TOML" in _err("[markerset\nname = 1")


def test_error_unknown_marker_in_segment() -> None:
    text = TINY.replace('markers = ["LA", "RA", "C"]', 'markers = ["LA", "RA", "Q"]')
    assert "segment 'top': unknown marker 'Q'" in _err(text)


def test_error_duplicate_marker() -> None:
    text = TINY.replace("C = [50.0", "LA = [1.0, 2.0, 3.0]\nC = [50.0")
    assert "duplicate marker 'LA'" in _err(text)
    text = TINY.replace('["D", "LA", "E"]', '["D", "LA", "D"]')
    assert "segment 'low': marker 'D' listed twice" in _err(text)


def test_error_bad_units_and_missing_keys() -> None:
    assert "units must be 'mm' or 'm', got 'cm'" in _err(TINY.replace('"mm"', '"cm"'))
    assert "missing required key 'units'" in _err(TINY.replace('units = "mm"', ""))
    assert "missing required key 'name'" in _err(TINY.replace('name = "tiny"', ""))
    assert "missing required table [reference]" in _err(TINY.replace("[reference]", "[other]"))
    assert "unknown key 'tolerence_mm'" in _err(
        TINY.replace("[markerset]", "[markerset]\ntolerence_mm = 2")
    )


def test_error_bad_positions() -> None:
    assert "marker 'C' must be 3 finite numbers" in _err(
        TINY.replace("[50.0, 0.0, 1200.0]", "[50.0, 0.0]")
    )
    assert "marker 'C' must be a finite number" in _err(
        TINY.replace("[50.0, 0.0, 1200.0]", "[50.0, nan, 1.0]")
    )
    assert "marker 'C' must be a finite number" in _err(
        TINY.replace("[50.0, 0.0, 1200.0]", '[50.0, "a", 1.0]')
    )


def test_error_pairs() -> None:
    assert "marker 'LA' paired with itself" in _err(
        TINY.replace('[["LA", "RA"]]', '[["LA", "LA"]]')
    )
    text = TINY.replace('[["LA", "RA"]]', '[["LA", "RA"], ["C", "LA"]]')
    assert "marker 'LA' is already in pair" in _err(text)
    assert "unknown marker 'RX'" in _err(TINY.replace('[["LA", "RA"]]', '[["LA", "RX"]]'))


def test_error_segments_and_joints() -> None:
    assert "segment 'top': needs at least 2 markers" in _err(
        TINY.replace('["LA", "RA", "C"]', '["LA"]')
    )
    text = TINY.replace('parent = "low"', 'parent = "hips"')
    assert "joint 'waist': unknown segment 'hips'" in _err(text)
    assert "segment 'low': 'rigid' must be true or false" in _err(
        TINY.replace("rigid = false", 'rigid = "no"')
    )
    text = TINY.replace('name = "low"', 'name = "top"')
    assert "segment 'top': duplicate segment name" in _err(text)


def _with_positions(text: str, segment_markers: str, positions: str) -> str:
    return text.replace(
        f"markers = {segment_markers}", f"markers = {segment_markers}\npositions = {positions}"
    )


def test_error_positions_contradict_reference() -> None:
    # LA-RA is 200 mm in the reference; the segment says 212 mm.
    text = _with_positions(
        TINY, '["LA", "RA", "C"]', "{ LA = [0, 106, 0], RA = [0, -106, 0], C = [50, 0, 200] }"
    )
    message = _err(text, "set.toml")
    assert (
        "segment 'top': distance LA-RA 212.0 mm contradicts the reference pose (200.0 mm)"
        in message
    )
    # Within the tolerance (5 mm) it is fine.
    text = _with_positions(
        TINY, '["LA", "RA", "C"]', "{ LA = [0, 102, 0], RA = [0, -102, 0], C = [50, 0, 200] }"
    )
    assert parse_markerset(text, "ok.toml").segments[0].positions_m is not None
    bad_key = _with_positions(
        TINY, '["LA", "RA", "C"]', "{ LA = [0, 100, 0], RA = [0, -100, 0], E = [0, 0, 0] }"
    )
    assert "segment 'top': positions: unknown marker 'E'" in _err(bad_key)


def test_error_rigid_segments_contradict_each_other() -> None:
    # Two rigid segments share LA and RA; each is within 5 mm of the reference's 200 mm,
    # but they differ from each other by 8 mm.
    text = TINY + (
        '\n[[segments]]\nname = "arms"\nmarkers = ["LA", "RA"]\n'
        "positions = { LA = [0, 98, 0], RA = [0, -98, 0] }\n"
    )
    text = _with_positions(
        text, '["LA", "RA", "C"]', "{ LA = [0, 102, 0], RA = [0, -102, 0], C = [50, 0, 200] }"
    )
    message = _err(text, "two.toml")
    assert "segment 'arms': distance LA-RA 196.0 mm contradicts segment 'top' (204.0 mm)" in message
    # A near-rigid segment may disagree with a rigid one (within the reference tolerance).
    assert parse_markerset(
        text.replace(
            'name = "arms"\nmarkers = ["LA", "RA"]',
            'name = "arms"\nmarkers = ["LA", "RA"]\nrigid = false',
        ),
        "ok.toml",
    )


def test_two_marker_rigid_segment_is_fine() -> None:
    text = TINY.replace('["LA", "RA", "C"]', '["LA", "RA"]')
    ms = parse_markerset(text, "two.toml")
    assert ms.segments[0].markers == ("LA", "RA") and ms.segments[0].rigid


def test_load_errors_name_the_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.toml"
    with pytest.raises(MarkerSetError, match=r"nope\.toml: no such marker-set file"):
        load_markerset(missing)
    with pytest.raises(MarkerSetError, match=r"nope\.toml"):
        markerset(missing)
    bad = tmp_path / "bad.toml"
    bad.write_text(TINY.replace('"mm"', '"inch"'))
    with pytest.raises(MarkerSetError, match=r"bad\.toml: \[markerset\]: units"):
        markerset(bad)
