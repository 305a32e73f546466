"""benchmarks/compare.py: the regression check against recorded figures, on fabricated outputs."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load() -> ModuleType:
    spec = importlib.util.spec_from_file_location(
        "bench_compare", ROOT / "benchmarks" / "compare.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


compare = _load()

RECORDED = """\
# fabricated figures for the tests
[[figure]]
name = "fake.speed"
script = "fake.py"
args = ["--fast"]
select = { case = "b" }
key = "speed"
value = 100.0
unit = "frames/s"
better = "higher"
date = "2026-01-01"
machine = "test"

[[figure]]
name = "fake.time"
script = "fake.py"
args = ["--fast"]
key = "summary.seconds"
value = 10
unit = "s"
better = "lower"
date = "2026-01-01"
machine = "test"

[[figure]]
name = "fake.rows.ratio"
script = "rows.py"
args = []
select = { detector = "bright" }
key = "ratio"
value = 0.5
unit = "ratio"
better = "higher"
date = "2026-01-01"
machine = "test"

[[figure]]
name = "fake.pair.first"
script = "rows.py"
args = []
key = "pair.ratio.0"
value = 2.0
unit = "x"
better = "higher"
date = "2026-01-01"
machine = "test"
"""


def stdout_fake(speed_b: float, seconds: float) -> str:
    """Text, JSON lines of which ``select`` must take the third, and a nested key."""
    return (
        "some table\n| a | b |\n{not json}\n"
        + json.dumps({"case": "a", "speed": 1.0})
        + "\n"
        + json.dumps({"case": "b", "note": "selected, but without the key"})
        + "\n"
        + json.dumps({"case": "b", "speed": speed_b})
        + "\n"
        + json.dumps({"summary": {"seconds": seconds}})
        + "\n"
    )


def stdout_rows(ratio: float = 0.5) -> str:
    """An indented object over several lines with rows in a list (as detect_speed.py prints)."""
    report = {
        "cpus": 2,
        "results": [{"detector": "colour", "ratio": 9.0}, {"detector": "bright", "ratio": ratio}],
    }
    return (
        "text before\n" + json.dumps(report, indent=1) + "\n" + '{"pair": {"ratio": [2.0, 1, 3]}}\n'
    )


def write(tmp_path: Path, runs: list[dict[str, Any]], recorded: str = RECORDED) -> list[str]:
    rec = tmp_path / "recorded.toml"
    rec.write_text(recorded)
    saved = tmp_path / "runs.json"
    saved.write_text(json.dumps({"version": 1, "runs": runs}))
    return ["--recorded", str(rec), "--from", str(saved)]


def fake_run(speed_b: float = 100.0, seconds: float = 10.0, code: int = 0) -> dict[str, Any]:
    out = stdout_fake(speed_b, seconds)
    return {"script": "fake.py", "args": ["--fast"], "returncode": code, "stdout": out}


def rows_run(ratio: float = 0.5) -> dict[str, Any]:
    return {"script": "rows.py", "args": [], "returncode": 0, "stdout": stdout_rows(ratio)}


def statuses(capsys: pytest.CaptureFixture[str]) -> dict[str, str]:
    out = capsys.readouterr().out
    return {line.split()[0]: line for line in out.splitlines() if line.startswith("fake.")}


def test_recorded_figures_all_found_exit_0(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    code = compare.main(write(tmp_path, [fake_run(), rows_run()]))
    out = capsys.readouterr().out
    assert code == 0
    assert "4 figures: 4 ok" in out and "no regression" in out
    for name in ("fake.speed", "fake.time", "fake.rows.ratio", "fake.pair.first"):
        assert name in out


@pytest.mark.parametrize(
    ("speed", "seconds", "worse"),
    [
        (75.0, 10.0, {"fake.speed"}),  # 25 % fewer frames/s (higher is better)
        (100.0, 12.5, {"fake.time"}),  # 25 % more seconds (lower is better)
        (75.0, 12.5, {"fake.speed", "fake.time"}),
        (85.0, 11.5, set()),  # 15 % worse each way: within the 20 % tolerance
        (130.0, 7.0, set()),  # better is not a failure
    ],
)
def test_worse_by_more_than_tolerance_is_flagged(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    speed: float,
    seconds: float,
    worse: set[str],
):
    code = compare.main(write(tmp_path, [fake_run(speed, seconds), rows_run()]))
    lines = statuses(capsys)
    assert {name for name, line in lines.items() if "WORSE" in line} == worse
    assert code == (1 if worse else 0)


def test_table_shows_recorded_now_and_change(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    compare.main(write(tmp_path, [fake_run(75.0, 11.5), rows_run()]))
    lines = statuses(capsys)
    speed = lines["fake.speed"].split()
    assert speed[:4] == ["fake.speed", "frames/s", "100", "75"]
    assert "-25.0 %" in lines["fake.speed"] and lines["fake.speed"].endswith("WORSE")
    assert "+15.0 %" in lines["fake.time"] and lines["fake.time"].endswith("ok")


def test_tolerance_option_and_per_figure_tolerance(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    args = write(tmp_path, [fake_run(85.0, 10.0), rows_run()])
    assert compare.main([*args, "--tolerance", "0.1"]) == 1
    assert "WORSE" in statuses(capsys)["fake.speed"]
    strict = RECORDED.replace('machine = "test"\n', 'machine = "test"\ntolerance = 0.01\n', 1)
    args = write(tmp_path, [fake_run(98.0, 10.0), rows_run()], strict)
    assert compare.main(args) == 1
    assert "WORSE" in statuses(capsys)["fake.speed"]


def test_select_picks_the_matching_object(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    # speed 1.0 of case "a" would be 99 % worse; case "b" (the selected one) is unchanged
    assert compare.main(write(tmp_path, [fake_run(100.0, 10.0), rows_run(0.45)])) == 0
    lines = statuses(capsys)
    assert lines["fake.speed"].split()[3] == "100"
    assert lines["fake.rows.ratio"].split()[3] == "0.45"  # the "bright" row, not "colour" 9.0


def test_missing_figures_are_failures(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    broken = fake_run()
    broken["stdout"] = json.dumps({"case": "b", "speed": 100.0}) + "\n"  # no summary.seconds
    assert compare.main(write(tmp_path, [broken, rows_run()])) == 1
    lines = statuses(capsys)
    assert "MISSING" in lines["fake.time"] and "ok" in lines["fake.speed"]

    # a script not in the saved runs, and a script that failed
    assert compare.main(write(tmp_path, [fake_run()])) == 1
    lines = statuses(capsys)
    assert "MISSING (not run)" in lines["fake.rows.ratio"]
    failed = {"script": "rows.py", "args": [], "returncode": 3, "stdout": "Traceback\n"}
    assert compare.main(write(tmp_path, [fake_run(), failed])) == 1
    assert "script exit 3" in statuses(capsys)["fake.pair.first"]


def test_json_objects_parses_lines_indented_objects_and_rows():
    objs = compare.json_objects(stdout_rows() + "{broken\n" + stdout_fake(5.0, 1.0))
    assert [o.get("detector") for o in objs if "detector" in o] == ["colour", "bright"]
    assert objs[0]["cpus"] == 2 and len(objs) == 1 + 2 + 1 + 4
    assert compare.lookup(objs[3], "pair.ratio.2") == 3
    with pytest.raises(KeyError):
        compare.lookup(objs[3], "pair.ratio.3")
    whole = compare.json_objects(json.dumps({"a": 1}, indent=2))
    assert whole == [{"a": 1}]


def test_only_skip_slow_and_requires(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    args = write(tmp_path, [fake_run(), rows_run()])
    assert compare.main([*args, "--only", "rows"]) == 0
    out = capsys.readouterr().out
    assert "fake.rows.ratio" in out and "fake.speed" not in out

    marked = RECORDED.replace(
        'name = "fake.speed"\n', 'name = "fake.speed"\nslow = true\nrequires = ["no/such/file"]\n'
    )
    args = write(tmp_path, [fake_run(1.0), rows_run()], marked)
    assert compare.main([*args, "--skip-slow"]) == 0
    assert "fake.speed" not in capsys.readouterr().out
    assert compare.main(args) == 0  # skipped for the absent file, not a failure
    assert "skipped (no no/such/file)" in statuses(capsys)["fake.speed"]


def test_save_then_from_and_update(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    args = write(tmp_path, [fake_run(70.0, 20.0), rows_run()])
    again = tmp_path / "again.json"
    assert compare.main([*args, "--save", str(again)]) == 1
    saved = json.loads(again.read_text())
    assert {r["script"] for r in saved["runs"]} == {"fake.py", "rows.py"}

    rec = tmp_path / "recorded.toml"
    assert compare.main(["--recorded", str(rec), "--from", str(again), "--update"]) == 0
    text = rec.read_text()
    assert text.startswith("# fabricated figures") and "value = 70\n" in text
    assert "value = 20\n" in text and 'date = "2026-01-01"' not in text
    capsys.readouterr()
    assert compare.main(["--recorded", str(rec), "--from", str(again)]) == 0
    figures = {f.name: f.value for f in compare.load_figures(rec)}
    assert figures == {
        "fake.speed": 70.0,
        "fake.time": 20.0,
        "fake.rows.ratio": 0.5,
        "fake.pair.first": 2.0,
    }


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (('better = "higher"', 'better = "more"'), "better must be"),
        (('unit = "s"\n', ""), "missing unit"),
        (("value = 10\n", 'value = "ten"\n'), "value must be a number"),
        (('name = "fake.time"', 'name = "fake.speed"'), "name recorded twice"),
        (("[[figure]]", "[[figure"), "not valid TOML"),
    ],
)
def test_bad_recorded_file_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], edit: tuple[str, str], message: str
):
    args = write(tmp_path, [fake_run(), rows_run()], RECORDED.replace(*edit, 1))
    assert compare.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_the_recorded_file_is_consistent():
    figures = compare.load_figures(compare.RECORDED)
    assert 10 <= len(figures) <= 60
    for f in figures:
        assert (ROOT / "benchmarks" / f.script).is_file(), f.name
        assert f.date.count("-") == 2 and f.machine
    assert any(f.slow for f in figures)
    # every run of a script is one group; scripts that need no shared data are not marked so
    assert len({f.group for f in figures}) < len(figures)
