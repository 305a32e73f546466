"""Run the benchmarks and compare their figures with the recorded ones (``recorded.toml``).

::

    .venv/bin/python benchmarks/compare.py                     # everything (about 10 min)
    .venv/bin/python benchmarks/compare.py --skip-slow         # without the demo
    .venv/bin/python benchmarks/compare.py --only track.bts    # figures whose name contains it
    .venv/bin/python benchmarks/compare.py --save now.json     # keep the scripts' outputs
    .venv/bin/python benchmarks/compare.py --from now.json     # re-check them, run nothing
    .venv/bin/python benchmarks/compare.py --update            # record this run's figures

Each ``[[figure]]`` of ``benchmarks/recorded.toml`` names a script under
``benchmarks/``, its arguments, and where its number is in what the script
prints: ``select`` (optional) keeps, among the JSON objects on the script's
stdout, those whose keys equal the given values, and ``key`` is a dotted path
(integers index lists, ``speed_ratios.opticap_over_opencv_2views.0``) into the
first of them that has it. The JSON objects are every line of stdout that
starts with ``{`` and parses (an indented object over several lines included),
and the dictionaries inside their lists (the ``results`` rows of
``detect_speed.py``).

Figures with the same script and arguments share one run. Scripts run one after
another with this interpreter, in the repository root. A figure is **WORSE**
when it is more than the tolerance (default 20 %) worse in its ``better``
direction (``higher``: now < recorded x (1 - tol); ``lower``: now > recorded x
(1 + tol)); a figure's own ``tolerance`` overrides the default for it. A figure
that is not found (script failed, object or key absent, not a number) is
**MISSING**. Figures whose ``requires`` paths (relative to the repository root)
are absent are **skipped**, and their script is not run. Exit status: 1 when any
figure is WORSE or MISSING, 2 on a bad command line or recorded file, else 0.
``--update`` rewrites the recorded values and dates from this run (after a
deliberate change), keeping the rest of the file as it is.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import subprocess
import sys
import time
import tomllib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from opticap.errors import OpticapError  # noqa: E402

RECORDED = ROOT / "benchmarks" / "recorded.toml"
SAVE_VERSION = 1
REQUIRED = ("name", "script", "key", "value", "unit", "better", "date", "machine")


@dataclass(frozen=True)
class Figure:
    """One recorded figure of ``recorded.toml``."""

    name: str
    script: str
    args: tuple[str, ...]
    key: str
    value: float
    unit: str
    better: str
    date: str
    machine: str
    select: dict[str, Any] = field(default_factory=dict)
    slow: bool = False
    tolerance: float | None = None
    requires: tuple[str, ...] = ()

    @property
    def group(self) -> tuple[str, tuple[str, ...]]:
        """The run this figure comes from: (script, args)."""
        return (self.script, self.args)


@dataclass(frozen=True)
class Row:
    """One line of the comparison: a figure, what it is now, and the verdict."""

    figure: Figure
    now: float | None
    status: str  # "ok", "better", "WORSE", "MISSING" or "skipped"
    note: str = ""

    @property
    def change(self) -> float | None:
        """(now - recorded) / |recorded|, or None where unknown."""
        if self.now is None or self.figure.value == 0:
            return None
        return (self.now - self.figure.value) / abs(self.figure.value)

    @property
    def failed(self) -> bool:
        return self.status in ("WORSE", "MISSING")


# ----------------------------------------------------------------------------- recorded figures


def load_figures(path: Path) -> list[Figure]:
    """Read and check the ``[[figure]]`` tables of a recorded file.

    Raises
    ------
    OpticapError
        The file is missing, not TOML, or a figure lacks a field or has a bad one.
    """
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise OpticapError(f"{path}: no such recorded-figures file") from None
    except tomllib.TOMLDecodeError as exc:
        raise OpticapError(f"{path}: not valid TOML ({exc})") from None
    tables = data.get("figure", [])
    if not isinstance(tables, list) or not tables:
        raise OpticapError(f"{path}: expected [[figure]] tables, found none")
    figures, names = [], set()
    for i, t in enumerate(tables):
        where = f"{path}: figure {i + 1} ({t.get('name', '?')})"
        missing = [k for k in REQUIRED if k not in t]
        if missing:
            raise OpticapError(f"{where}: missing {', '.join(missing)}")
        if t["better"] not in ("lower", "higher"):
            raise OpticapError(f"{where}: better must be 'lower' or 'higher', not {t['better']!r}")
        value = t["value"]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise OpticapError(f"{where}: value must be a number, not {value!r}")
        args = t.get("args", [])
        if not isinstance(args, list) or not all(isinstance(a, str) for a in args):
            raise OpticapError(f"{where}: args must be a list of strings")
        select = t.get("select", {})
        if not isinstance(select, dict):
            raise OpticapError(f"{where}: select must be an inline table")
        tol = t.get("tolerance")
        if tol is not None and (isinstance(tol, bool) or not isinstance(tol, int | float)):
            raise OpticapError(f"{where}: tolerance must be a number")
        if t["name"] in names:
            raise OpticapError(f"{where}: name recorded twice")
        names.add(t["name"])
        figures.append(
            Figure(
                name=str(t["name"]),
                script=str(t["script"]),
                args=tuple(args),
                key=str(t["key"]),
                value=float(value),
                unit=str(t["unit"]),
                better=str(t["better"]),
                date=str(t["date"]),
                machine=str(t["machine"]),
                select=dict(select),
                slow=bool(t.get("slow", False)),
                tolerance=None if tol is None else float(tol),
                requires=tuple(str(r) for r in t.get("requires", [])),
            )
        )
    return figures


def update_recorded(text: str, values: dict[str, float], date: str) -> str:
    """``recorded.toml``'s text with ``value`` and ``date`` replaced for the named figures.

    Only the ``value = ...`` and ``date = ...`` lines of each ``[[figure]]`` block
    whose ``name`` is in ``values`` change; comments and layout are kept.
    """
    blocks = re.split(r"(?m)^(?=\[\[figure\]\]\s*$)", text)
    out = []
    for block in blocks:
        m = re.search(r'(?m)^name\s*=\s*"([^"]*)"', block)
        if block.startswith("[[figure]]") and m and m.group(1) in values:
            value = values[m.group(1)]
            block = re.sub(r"(?m)^value\s*=.*$", f"value = {format_toml_number(value)}", block)
            block = re.sub(r"(?m)^date\s*=.*$", f'date = "{date}"', block)
        out.append(block)
    return "".join(out)


def format_toml_number(x: float) -> str:
    """A number as TOML: integers without a decimal point, floats to 6 significant digits."""
    if float(x).is_integer() and abs(x) < 1e15:
        return str(int(x))
    return repr(float(f"{x:.6g}"))


# ----------------------------------------------------------------------------- script outputs


def json_objects(stdout: str) -> list[dict[str, Any]]:
    """The JSON objects in a script's stdout, in order, with the dicts inside their lists.

    A candidate starts at a line whose first character is ``{``; it may run over
    several lines (``json.dumps(..., indent=1)``). Lines that do not parse are text.
    """
    decoder = json.JSONDecoder()
    found: list[dict[str, Any]] = []
    pos = parsed_to = 0
    for line in stdout.splitlines(keepends=True):
        start, pos = pos, pos + len(line)
        if not line.startswith("{") or start < parsed_to:
            continue
        try:
            obj, end = decoder.raw_decode(stdout, start)
        except json.JSONDecodeError:
            continue
        if isinstance(obj, dict):
            found.extend(_expand(obj))
            parsed_to = end
    return found


def _expand(obj: dict[str, Any]) -> Iterator[dict[str, Any]]:
    yield obj
    for value in obj.values():
        if isinstance(value, list):
            for item in value:
                if isinstance(item, dict):
                    yield from _expand(item)


def lookup(obj: Any, key: str) -> Any:
    """``obj`` at a dotted path: dict keys, or integers for list items. Raises KeyError."""
    for part in key.split("."):
        if isinstance(obj, dict) and part in obj:
            obj = obj[part]
        elif (
            isinstance(obj, list)
            and re.fullmatch(r"-?\d+", part)
            and -len(obj) <= int(part) < len(obj)
        ):
            obj = obj[int(part)]
        else:
            raise KeyError(part)
    return obj


def matches(obj: dict[str, Any], select: dict[str, Any]) -> bool:
    """Whether every ``select`` key (dotted) is in ``obj`` with an equal value."""
    for k, v in select.items():
        try:
            if lookup(obj, k) != v:
                return False
        except KeyError:
            return False
    return True


def find(figure: Figure, objects: Sequence[dict[str, Any]]) -> tuple[float | None, str]:
    """The figure's number in the first selected object that has its key, or None and why not."""
    chosen = [o for o in objects if matches(o, figure.select)]
    if not chosen:
        return None, f"no object with {figure.select}" if figure.select else "no JSON output"
    for obj in chosen:
        try:
            value = lookup(obj, figure.key)
        except KeyError:
            continue
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
        ):
            return None, f"{figure.key} is {value!r}, not a number"
        return float(value), ""
    return None, f"no key {figure.key!r} in {len(chosen)} selected objects"


# ----------------------------------------------------------------------------- comparison


def judge(figure: Figure, now: float, tolerance: float) -> str:
    """``WORSE``, ``better`` (by more than the tolerance) or ``ok``."""
    tol = figure.tolerance if figure.tolerance is not None else tolerance
    rec = figure.value
    up, down = rec + tol * abs(rec), rec - tol * abs(rec)
    if figure.better == "higher":
        return "WORSE" if now < down else "better" if now > up else "ok"
    return "WORSE" if now > up else "better" if now < down else "ok"


def compare(
    figures: Sequence[Figure],
    runs: dict[tuple[str, tuple[str, ...]], dict[str, Any]],
    tolerance: float,
) -> list[Row]:
    """One row per figure, against the runs keyed by (script, args)."""
    rows = []
    for fig in figures:
        run = runs.get(fig.group)
        if run is None:
            rows.append(Row(fig, None, "MISSING", "not run"))
            continue
        if run.get("skipped"):
            rows.append(Row(fig, None, "skipped", str(run["skipped"])))
            continue
        value, why = find(fig, json_objects(str(run.get("stdout", ""))))
        if value is None and run.get("returncode", 0) != 0:
            why = f"script exit {run['returncode']}"
        if value is None:
            rows.append(Row(fig, None, "MISSING", why))
        else:
            rows.append(Row(fig, value, judge(fig, value, tolerance)))
    return rows


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.6g}"


def format_table(rows: Sequence[Row]) -> str:
    """The comparison as aligned text: figure, unit, recorded, now, change, status."""
    head = ("figure", "unit", "recorded", "now", "change", "status")
    body = []
    for r in rows:
        change = "-" if r.change is None else f"{round(100 * r.change, 1) + 0.0:+.1f} %"
        status = r.status + (f" ({r.note})" if r.note else "")
        body.append(
            (r.figure.name, r.figure.unit, _num(r.figure.value), _num(r.now), change, status)
        )
    widths = [max(len(x[i]) for x in [head, *body]) for i in range(len(head) - 1)]
    lines = []
    for cells in [head, *body]:
        parts = [
            c.ljust(w) if i < 2 else c.rjust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=False))
        ]
        lines.append("  ".join([*parts, cells[-1]]).rstrip())
    n_bad = sum(r.failed for r in rows)
    lines.append(
        f"{len(rows)} figures: {sum(r.status in ('ok', 'better') for r in rows)} ok "
        f"({sum(r.status == 'better' for r in rows)} better), "
        f"{sum(r.status == 'WORSE' for r in rows)} worse, "
        f"{sum(r.status == 'MISSING' for r in rows)} missing, "
        f"{sum(r.status == 'skipped' for r in rows)} skipped" + ("" if n_bad else "; no regression")
    )
    return "\n".join(lines)


# ----------------------------------------------------------------------------- running


def run_script(script: str, args: Sequence[str], timeout_s: float) -> dict[str, Any]:
    """Run ``benchmarks/<script> args`` with this interpreter in the repository root."""
    t0 = time.perf_counter()
    try:
        done = subprocess.run(
            [sys.executable, str(ROOT / "benchmarks" / script), *args],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=False,
        )
        code, stdout, stderr = done.returncode, done.stdout, done.stderr
    except subprocess.TimeoutExpired as exc:
        code = -1
        stdout = exc.stdout.decode() if isinstance(exc.stdout, bytes) else exc.stdout or ""
        stderr = f"timed out after {timeout_s:g} s"
    return {
        "script": script,
        "args": list(args),
        "returncode": code,
        "seconds": round(time.perf_counter() - t0, 1),
        "stdout": stdout,
        "stderr_tail": stderr[-4000:],
    }


def load_runs(path: Path) -> dict[tuple[str, tuple[str, ...]], dict[str, Any]]:
    """Runs saved by ``--save``, keyed by (script, args)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise OpticapError(f"{path}: no such saved-runs file") from None
    except json.JSONDecodeError as exc:
        raise OpticapError(f"{path}: not JSON ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("runs"), list):
        raise OpticapError(f"{path}: expected an object with a 'runs' list (from --save)")
    return {(str(r["script"]), tuple(r.get("args", []))): r for r in data["runs"]}


def save_runs(path: Path, runs: dict[tuple[str, tuple[str, ...]], dict[str, Any]]) -> None:
    data = {
        "version": SAVE_VERSION,
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "python": sys.version.split()[0],
        "runs": list(runs.values()),
    }
    path.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument(
        "--only", metavar="SUBSTR", help="figures whose name (or script) contains it"
    )
    parser.add_argument("--skip-slow", action="store_true", help="leave out figures marked slow")
    parser.add_argument(
        "--from", dest="from_file", type=Path, metavar="FILE", help="saved runs: run nothing"
    )
    parser.add_argument(
        "--save", type=Path, metavar="FILE", help="write the runs' outputs here (JSON)"
    )
    parser.add_argument("--tolerance", type=float, default=0.2, help="relative, default 0.2")
    parser.add_argument(
        "--update", action="store_true", help="rewrite the recorded values and dates"
    )
    parser.add_argument(
        "--recorded", type=Path, default=RECORDED, help="default benchmarks/recorded.toml"
    )
    parser.add_argument("--timeout", type=float, default=1800.0, help="seconds per script run")
    args = parser.parse_args(argv)
    if not 0 <= args.tolerance < 1:
        parser.error("--tolerance: expected a fraction in [0, 1), e.g. 0.2")
    try:
        figures = load_figures(args.recorded)
        saved = load_runs(args.from_file) if args.from_file else None
    except OpticapError as exc:
        print(f"compare: {exc}", file=sys.stderr)
        return 2
    if args.only:
        figures = [f for f in figures if args.only in f.name or args.only in f.script]
    if args.skip_slow:
        figures = [f for f in figures if not f.slow]
    if not figures:
        print("compare: no figure left to check", file=sys.stderr)
        return 2

    runs: dict[tuple[str, tuple[str, ...]], dict[str, Any]] = {}
    for fig in figures:
        if fig.group in runs:
            continue
        absent = [r for r in fig.requires if not (ROOT / r).exists()]
        if absent:
            runs[fig.group] = {
                "script": fig.script,
                "args": list(fig.args),
                "skipped": f"no {absent[0]}",
            }
        elif saved is not None:
            if fig.group in saved:
                runs[fig.group] = saved[fig.group]
        else:
            print(f"running {fig.script} {' '.join(fig.args)}", file=sys.stderr, flush=True)
            runs[fig.group] = run_script(fig.script, fig.args, args.timeout)
            run = runs[fig.group]
            print(f"  exit {run['returncode']}, {run['seconds']} s", file=sys.stderr, flush=True)
            if run["returncode"] != 0:
                print(run["stderr_tail"][-1500:], file=sys.stderr)
    if args.save:
        save_runs(args.save, {k: v for k, v in runs.items() if not v.get("skipped")})
    rows = compare(figures, runs, args.tolerance)
    print(format_table(rows))
    if args.update:
        found = {r.figure.name: r.now for r in rows if r.now is not None}
        text = args.recorded.read_text(encoding="utf-8")
        args.recorded.write_text(
            update_recorded(text, found, time.strftime("%Y-%m-%d")), encoding="utf-8"
        )
        print(f"updated {len(found)} figures in {args.recorded}")
        return 1 if any(r.status == "MISSING" for r in rows) else 0
    return 1 if any(r.failed for r in rows) else 0


if __name__ == "__main__":
    raise SystemExit(main())
