"""Reading C3D files: the real files in shared/data, and made-up good and bad ones."""

from __future__ import annotations

import struct
import subprocess
import sys
from pathlib import Path

import ezc3d
import numpy as np
import pytest

from opticap.errors import DataFileError
from opticap.io.c3d import MarkerMotion, read_c3d, unique_marker_names

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
C3D_DIR = SHARED / "c3d"
SRC = Path(__file__).resolve().parents[1] / "src"

# shared/data/README.md: markers, rate, frames; None where the file is refused.
READ = {
    "btkdata/c3d.org/sample01/Eb015pi.c3d": (26, 50.0, 450),
    "btkdata/c3d.org/sample01/Eb015pr.c3d": (26, 50.0, 450),
    "btkdata/c3d.org/sample01/Eb015si.c3d": (26, 50.0, 450),
    "btkdata/c3d.org/sample01/Eb015sr.c3d": (26, 50.0, 450),
    "btkdata/c3d.org/sample01/Eb015vi.c3d": (26, 50.0, 450),
    "btkdata/c3d.org/sample01/Eb015vr.c3d": (26, 50.0, 450),
    "btkdata/c3d.org/sample20/phasespace_sample.c3d": (40, 30.0, 701),
    "btkdata/gait/Analysis.c3d": (24, 100.0, 101),
    "btkdata/gait/FunctionalWalk.c3d": (146, 120.0, 438),
    "btkdata/gait/PiG_Motion3_FF.c3d": (97, 100.0, 293),
    "btkdata/others/Gait.c3d": (33, 100.0, 487),
    "btkdata/others/Res16bits.c3d": (44, 100.0, 100),
    "cmu/01_01.c3d": (42, 120.0, 2751),
}
REFUSED = {
    "btkdata/c3d.org/sample06/MACsample.c3d": "no ANALOG:OFFSET",
    "btkdata/c3d.org/sample13/Dance.c3d": "OFFSET parameter is not an INT",
    "btkdata/c3d.org/sample13/golfswing.c3d": "OFFSET parameter is not an INT",
    "btkdata/others/mocap36.c3d": "overruns the next record",
}

#: The header's first frame where it is not 1 (trials cut from a longer recording).
FIRST_FRAME = {
    "cmu/01_01.c3d": 40,
    "btkdata/gait/FunctionalWalk.c3d": 480,
    "btkdata/gait/PiG_Motion3_FF.c3d": 725,
}

needs_shared = pytest.mark.skipif(
    not C3D_DIR.is_dir(), reason=f"shared C3D files not found at {C3D_DIR}"
)


def shared_file(relative: str) -> Path:
    path = C3D_DIR / relative
    if not path.is_file():
        pytest.skip(f"shared file {path} not found")
    return path


def write_c3d(
    path: Path,
    points_file_units: np.ndarray,
    labels: tuple[str, ...],
    *,
    rate_hz: float = 100.0,
    units: str = "mm",
    n_analog: int = 0,
) -> Path:
    """A C3D file written by ezc3d: points (F, M, 3) in ``units``, NaN for a gap."""
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [rate_hz]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = labels
    c3d["parameters"]["POINT"]["UNITS"]["value"] = [units]
    n_frames, n_markers, _ = points_file_units.shape
    data = np.ones((4, n_markers, n_frames))
    data[:3] = np.transpose(points_file_units, (2, 1, 0))
    c3d["data"]["points"] = data
    if n_analog:
        c3d["parameters"]["ANALOG"]["RATE"]["value"] = [2 * rate_hz]
        c3d["parameters"]["ANALOG"]["LABELS"]["value"] = tuple(f"a{i}" for i in range(n_analog))
        c3d["data"]["analogs"] = np.zeros((1, n_analog, 2 * n_frames))
    c3d.write(str(path))
    return path


def smooth_points(n_frames: int = 20, n_markers: int = 3) -> np.ndarray:
    t = np.arange(n_frames)[:, None]
    k = np.arange(n_markers)[None, :]
    return np.stack([100 + 10 * t + k, 200 + 5 * k + 0 * t, 300 + 2 * t * k], axis=-1).astype(float)


# --------------------------------------------------------------------------- shared files


@needs_shared
def test_every_shared_c3d_is_read_or_refused_cleanly() -> None:
    found = sorted(str(p.relative_to(C3D_DIR)) for p in C3D_DIR.rglob("*.c3d"))
    assert found == sorted([*READ, *REFUSED]), "a C3D file in shared/data is not in the table"
    for relative in found:
        path = C3D_DIR / relative
        if relative in READ:
            n_markers, rate, n_frames = READ[relative]
            motion = read_c3d(path)
            assert (motion.n_markers, motion.rate_hz, motion.n_frames) == (
                n_markers,
                rate,
                n_frames,
            ), relative
            assert motion.points_world.shape == (n_frames, n_markers, 3)
            assert motion.first_frame == FIRST_FRAME.get(relative, 1), relative
            assert len(set(motion.names)) == n_markers
        else:
            with pytest.raises(DataFileError) as info:
                read_c3d(path)
            message = str(info.value)
            assert message.startswith(f"{path}: cannot read C3D: "), message
            assert REFUSED[relative] in message
            assert "\n" not in message


@needs_shared
def test_cmu_file_in_metres_with_gaps_as_nan() -> None:
    motion = read_c3d(shared_file("cmu/01_01.c3d"))
    assert motion.source_units == "mm"
    assert motion.first_frame == 40  # the header's (1-based) first frame
    head = motion.select(["LFHD", "RFHD", "LBHD", "RBHD"]).points_world[..., 2]
    assert 1.5 < np.nanmedian(head) < 1.9  # metres, z up
    # RBAC-1 is valid in a handful of frames only; invalid samples are NaN everywhere.
    valid = np.isfinite(motion.marker("RBAC-1")).all(axis=1)
    assert 0 < valid.mean() < 0.01
    gaps = ~np.isfinite(motion.points_world).all(axis=-1)
    assert motion.residuals_m is not None
    assert np.array_equal(gaps, np.isnan(motion.residuals_m))
    # Residuals in metres: this old recording's are 0 to 12.75 mm (byte x 0.05 mm).
    assert np.nanmax(motion.residuals_m) <= 0.01276
    assert motion.camera_masks is not None and motion.camera_masks.max() <= 0x7F
    # The RBAC-1 samples that exist sit next to RBAC (the README: 1.4 mm).
    both = valid & np.isfinite(motion.marker("RBAC")).all(axis=1)
    gap = np.linalg.norm(motion.marker("RBAC-1")[both] - motion.marker("RBAC")[both], axis=1)
    assert np.median(gap) < 0.005


@needs_shared
def test_byte_orders_give_the_same_trajectories() -> None:
    """Intel, SGI (big-endian, swapped by opticap) and DEC files of one trial agree."""
    motions = {
        k: read_c3d(shared_file(f"btkdata/c3d.org/sample01/Eb015{k}.c3d"))
        for k in ("pi", "pr", "si", "sr", "vi", "vr")
    }
    for key, motion in motions.items():
        assert motion.names == motions["pi"].names, key
        np.testing.assert_array_equal(
            np.isnan(motion.points_world), np.isnan(motions["pi"].points_world)
        )
    for kind in ("i", "r"):
        reference = motions["p" + kind].points_world
        np.testing.assert_array_equal(motions["s" + kind].points_world, reference)
        np.testing.assert_allclose(motions["v" + kind].points_world, reference, atol=1e-9)
    # Integer files store mm / 12 (POINT:SCALE 0.0833): within half a step of the float file.
    step_m = 0.0833333 * 1e-3
    difference = np.abs(motions["pi"].points_world - motions["pr"].points_world)
    assert np.nanmax(difference) <= step_m / 2 + 1e-9
    # Residuals and camera masks are decoded by the standard in every encoding
    # (ezc3d 1.7 swaps their bytes in float files, pyomeca/ezc3d#386). The
    # standard's own example: word 0x3E10, cameras 2 to 6, residual 16 x 0.0833 mm.
    for key, motion in motions.items():
        assert motion.residuals_m is not None and motion.camera_masks is not None
        np.testing.assert_allclose(motion.residuals_m, motions["pi"].residuals_m, atol=1e-9)
        np.testing.assert_array_equal(motion.camera_masks, motions["pi"].camera_masks)
        assert motion.camera_masks[0, 0] == 0b0111110, key
        assert motion.residuals_m[0, 0] == pytest.approx(16 * 0.0833333e-3, rel=1e-5), key


@needs_shared
def test_duplicate_and_empty_labels_get_unique_names() -> None:
    gait = read_c3d(shared_file("btkdata/others/Gait.c3d"))
    assert gait.names.count("RKNE") == 1 and "RKNE_2" in gait.names
    assert "LFOO_2" in gait.names
    valid = np.isfinite(gait.points_world).all(axis=-1).mean()
    assert 0.35 < valid < 0.45  # README: 40 % valid, real gaps
    eb = read_c3d(shared_file("btkdata/c3d.org/sample01/Eb015pi.c3d"))
    assert eb.names[:3] == ("RFT1", "RFT2", "RFT3")  # 48 labels for 26 points: the first 26


@needs_shared
def test_file_without_parameter_section_read_from_the_header() -> None:
    motion = read_c3d(shared_file("btkdata/c3d.org/sample20/phasespace_sample.c3d"))
    assert motion.names[:3] == ("*0", "*1", "*2")
    assert motion.source_units == "mm"
    z = motion.points_world[..., 2]
    assert 1.6 < np.nanmax(z) < 1.9  # a standing person, z up, in metres
    assert 0.9 < np.isfinite(z).mean() < 1.0  # samples with residual -1 are NaN


# --------------------------------------------------------------------------- made-up files


def test_round_trip_units_gaps_and_labels(tmp_path: Path) -> None:
    points = smooth_points()
    points[5, 1] = np.nan  # a gap
    points[7, 2] = 0.0  # an all-zero sample, how writers mark a gap
    path = write_c3d(tmp_path / "a.c3d", points, ("A", " A ", ""), rate_hz=250.0, units="cm")
    motion = read_c3d(path)
    assert motion.names == ("A", "A_2", "*2")
    assert motion.rate_hz == 250.0 and motion.source_units == "cm"
    expected = points * 0.01
    expected[7, 2] = np.nan
    np.testing.assert_allclose(motion.points_world, expected, atol=1e-7, equal_nan=True)
    for units, metres in (("mm", 1e-3), ("m", 1.0)):
        again = read_c3d(write_c3d(tmp_path / f"{units}.c3d", points, ("A", "B", "C"), units=units))
        np.testing.assert_allclose(again.points_world[0], points[0] * metres, rtol=1e-6)


def test_unknown_units_are_refused(tmp_path: Path) -> None:
    path = write_c3d(tmp_path / "f.c3d", smooth_points(), ("A", "B", "C"), units="ft")
    with pytest.raises(DataFileError, match=r"POINT:UNITS 'ft'"):
        read_c3d(path)


@pytest.mark.parametrize(
    ("content", "reason"),
    [
        (b"", "shorter than the 512-byte C3D header"),
        (b"\x02P" + bytes(100), "shorter than the 512-byte C3D header"),
        (b"hello world\n" * 100, "not a C3D file"),
        (b"\x02P" + bytes(510) + bytes([1, 80, 1, 99]) + bytes(508), "unknown processor type 99"),
    ],
)
def test_not_c3d_is_refused(tmp_path: Path, content: bytes, reason: str) -> None:
    path = tmp_path / "bad.c3d"
    path.write_bytes(content)
    with pytest.raises(DataFileError, match=reason) as info:
        read_c3d(path)
    assert str(info.value).startswith(f"{path}: cannot read C3D: ")


def test_missing_file_and_folder_are_refused(tmp_path: Path) -> None:
    with pytest.raises(DataFileError, match="cannot read C3D: No such file"):
        read_c3d(tmp_path / "absent.c3d")
    with pytest.raises(DataFileError, match="cannot read C3D"):
        read_c3d(tmp_path)


def test_truncated_file_is_refused(tmp_path: Path) -> None:
    path = write_c3d(tmp_path / "t.c3d", smooth_points(n_frames=40), ("A", "B", "C"))
    data = path.read_bytes()
    (data_block,) = struct.unpack("<H", data[16:18])
    frame_bytes = 3 * 4 * 4  # 3 markers of 4 float32 (x, y, z, residual)
    short = tmp_path / "short.c3d"
    short.write_bytes(data[: (data_block - 1) * 512 + 30 * frame_bytes + 5])  # 30.3 frames
    with pytest.raises(
        DataFileError, match=r"truncated: the header announces 40 frames, the file holds 30"
    ):
        read_c3d(short)


def _rename(data: bytes, old: bytes, new: bytes, occurrence: int = -1) -> bytes:
    """Rename a parameter (same length), the ``occurrence``-th match of ``old``."""
    starts = [i for i in range(len(data)) if data.startswith(old, i)]
    i = starts[occurrence]
    return data[:i] + new + data[i + len(new) :]


def test_analog_without_offset_refused_without_crash(tmp_path: Path) -> None:
    """ezc3d 1.7 segfaults on analog channels without ANALOG:OFFSET or ANALOG:SCALE."""
    path = write_c3d(tmp_path / "an.c3d", smooth_points(), ("A", "B", "C"), n_analog=2)
    assert read_c3d(path).n_markers == 3
    data = path.read_bytes()
    no_offset = tmp_path / "no_offset.c3d"
    no_offset.write_bytes(_rename(data, b"OFFSET", b"OFFSEX"))
    # In a child process, so that a crash of the C++ reader fails this test only.
    code = (
        "import sys\n"
        "from opticap.io.c3d import read_c3d\n"
        "from opticap.errors import DataFileError\n"
        "try:\n"
        "    read_c3d(sys.argv[1])\n"
        "except DataFileError as exc:\n"
        "    print(exc)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code, str(no_offset)],
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(SRC)},
        timeout=120,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert "analog channels but no ANALOG:OFFSET parameter" in result.stdout


def test_corrupted_parameter_sections_never_crash(tmp_path: Path) -> None:
    """Random byte changes in the parameter section: read, or a DataFileError, never a crash."""
    good = write_c3d(tmp_path / "g.c3d", smooth_points(), ("A", "B", "C"), n_analog=2)
    data = good.read_bytes()
    rng = np.random.default_rng(7)
    start = (data[0] - 1) * 512
    paths = []
    for k in range(60):
        mutated = bytearray(data)
        for _ in range(int(rng.integers(1, 6))):
            mutated[int(rng.integers(start, start + 512 * data[start + 2]))] = int(
                rng.integers(256)
            )
        path = tmp_path / f"m{k}.c3d"
        path.write_bytes(bytes(mutated))
        paths.append(str(path))
    code = (
        "import sys\n"
        "from opticap.io.c3d import read_c3d\n"
        "from opticap.errors import DataFileError\n"
        "for p in sys.argv[1:]:\n"
        "    try:\n"
        "        read_c3d(p)\n"
        "        print('read')\n"
        "    except DataFileError:\n"
        "        print('refused')\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code, *paths],
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(SRC)},
        timeout=300,
        check=False,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    outcomes = result.stdout.split()
    assert len(outcomes) == len(paths)
    assert "refused" in outcomes  # the check does refuse some


def test_header_only_reading_matches_ezc3d(tmp_path: Path) -> None:
    """A float file with its parameter section blanked out reads from the header alone."""
    points = smooth_points(n_frames=12, n_markers=2)
    path = write_c3d(tmp_path / "h.c3d", points, ("A", "B"), rate_hz=60.0)
    data = bytearray(path.read_bytes())
    start = (data[0] - 1) * 512
    (scale,) = struct.unpack("<f", bytes(data[12:16]))
    assert scale < 0  # ezc3d writes float data
    data[start + 2] = 0  # no parameter blocks
    blank = tmp_path / "blank.c3d"
    blank.write_bytes(bytes(data))
    motion = read_c3d(blank)
    assert motion.names == ("*0", "*1") and motion.rate_hz == 60.0
    np.testing.assert_allclose(motion.points_world, points * 1e-3, rtol=1e-6)


# --------------------------------------------------------------------------- MarkerMotion


def small_motion() -> MarkerMotion:
    points = np.arange(10 * 3 * 3, dtype=float).reshape(10, 3, 3)
    return MarkerMotion(("a", "b", "c"), points, rate_hz=10.0, first_frame=5)


def test_marker_motion_helpers() -> None:
    motion = small_motion()
    assert motion.n_frames == 10 and motion.n_markers == 3
    np.testing.assert_allclose(motion.times_s, np.arange(10) / 10.0)
    assert motion.duration_s == pytest.approx(0.9)
    np.testing.assert_array_equal(motion.marker("b"), motion.points_world[:, 1])
    assert motion.select(["c", "a"]).names == ("c", "a")
    np.testing.assert_array_equal(motion.select(["c"]).points_world[:, 0], motion.marker("c"))
    assert motion.drop(["b"]).names == ("a", "c")
    part = motion.window(0.2, 0.5)
    assert part.n_frames == 3 and part.first_frame == 7
    np.testing.assert_array_equal(part.points_world, motion.points_world[2:5])
    empty = motion.window(5.0, 6.0)
    assert empty.points_world.shape == (0, 3, 3)
    with pytest.raises(KeyError, match="no marker 'z'"):
        motion.marker("z")
    with pytest.raises(ValueError):
        motion.window(0.5, 0.2)


def test_marker_motion_is_read_only_and_validated() -> None:
    motion = small_motion()
    with pytest.raises(ValueError):
        motion.points_world[0, 0, 0] = 1.0
    with pytest.raises(ValueError, match="unique"):
        MarkerMotion(("a", "a"), np.zeros((2, 2, 3)), 10.0)
    with pytest.raises(ValueError, match=r"expected shape \(F, M, 3\)"):
        MarkerMotion(("a",), np.zeros((2, 3)), 10.0)
    with pytest.raises(ValueError, match="2 markers on axis 1 but 1 names"):
        MarkerMotion(("a",), np.zeros((2, 2, 3)), 10.0)
    with pytest.raises(ValueError, match="rate_hz"):
        MarkerMotion(("a",), np.zeros((2, 1, 3)), 0.0)
    with pytest.raises(ValueError, match="residuals_m"):
        MarkerMotion(("a",), np.zeros((2, 1, 3)), 1.0, residuals_m=np.zeros(3))


def test_unique_marker_names() -> None:
    assert unique_marker_names(["X", "X", "X_2", ""]) == ("X", "X_3", "X_2", "*3")
    assert unique_marker_names([]) == ()
