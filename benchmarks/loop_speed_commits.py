"""The per-frame loop's speed and cold compile time at two commits or more, measured alternately.

    .venv/bin/python benchmarks/loop_speed_commits.py a1c1502 HEAD           # BTS, 3 rounds
    .venv/bin/python benchmarks/loop_speed_commits.py a1c1502 HEAD --cold    # + first run
    .venv/bin/python benchmarks/loop_speed_commits.py a1c1502 HEAD --cold-only --llvm

For a change that must not slow the loop (a restructuring): each commit is
checked out in a worktree of its own under ``--work`` (numba's cache is kept
per worktree), warmed, then the shared BTS take (``../shared/data``) is tracked
in turns, commit after commit, each round a fresh process pinned to one core:
nine times a process after one warm-up, median and best frames a second.
``--cold`` also times the first run after a fresh install: a 60-frame 4-camera
take tracked with an empty ``NUMBA_CACHE_DIR``, so that every compiled
function of the loop is compiled: wall and process CPU seconds (``--cold-only``
skips BTS; ``--llvm`` adds the seconds numba spent in LLVM, from its
``numba:llvm_lock`` events). Two commits or more are compared in turn. The
machine is shared: compare only figures of the same run, and read the best as
well as the median.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BTS = ROOT.parent / "shared" / "data" / "bts-gait9-7cam-ir"

#: Tracks BTS in the tree at argv[1] (old or new layout): median and best frames a second.
_TIME_BTS = r"""
import statistics, sys, time
sys.path.insert(0, sys.argv[1] + "/src")
try:
    from opticap.io.rigfile import load_rig
    from opticap.model.blobs import Blobs
    from opticap.tracking.track import track_take
except ImportError:
    from opticap.blobs import Blobs
    from opticap.rigfile import load_rig
    from opticap.track import track_take
bts = sys.argv[2]
rig = load_rig(bts + "/calibration.toml")
blobs = Blobs.from_csv(bts + "/detections.csv.gz").with_undistortion(rig)
n = int(sys.argv[3])
track_take(blobs, rig, 250.0)
times = []
for _ in range(n):
    t0 = time.perf_counter()
    track_take(blobs, rig, 250.0)
    times.append(time.perf_counter() - t0)
frames = 1686
print(f"{frames / statistics.median(times):.0f} {frames / min(times):.0f}")
"""

#: The first run with an empty compiler cache: seconds to track a short take.
_TIME_COLD = r"""
import sys, time
sys.path.insert(0, sys.argv[1] + "/src")
try:
    from opticap.tracking.track import track_take
except ImportError:
    from opticap.track import track_take
from opticap.synth.observe import real_motion_take
rig, obs = real_motion_take(4, 60, seed=1)
llvm = []
if len(sys.argv) > 2:  # --llvm: the time under numba's LLVM lock, outermost holds only
    from numba.core import event

    class _Lock(event.Listener):
        depth = 0
        def on_start(self, ev):
            self.depth += 1
            if self.depth == 1:
                self.t0 = time.perf_counter()
        def on_end(self, ev):
            self.depth -= 1
            if self.depth == 0:
                llvm.append(time.perf_counter() - self.t0)

    event.register("numba:llvm_lock", _Lock())
t0, c0 = time.perf_counter(), time.process_time()
track_take(obs.blobs, rig, 100.0)
print(f"{time.perf_counter() - t0:.1f} {time.process_time() - c0:.1f} {sum(llvm):.1f}")
"""


def _worktree(commit: str, work: Path) -> Path:
    rev = subprocess.run(
        ["git", "rev-parse", "--short", commit], cwd=ROOT, check=True, capture_output=True,
        text=True,
    ).stdout.strip()  # fmt: skip
    path = work / f"tree-{rev}"
    if not path.exists():
        subprocess.run(
            ["git", "worktree", "add", "-q", "--detach", str(path), rev], cwd=ROOT, check=True
        )
    return path


def _run(code: str, *args: str, env: dict[str, str] | None = None) -> str:
    command = [sys.executable, "-c", code, *args]
    if hasattr(os, "sched_setaffinity"):
        command = ["taskset", "-c", "1", *command] if _has_taskset() else command
    out = subprocess.run(command, check=True, capture_output=True, text=True, env=env)
    return out.stdout.strip().splitlines()[-1]


def _has_taskset() -> bool:
    return subprocess.run(["which", "taskset"], capture_output=True).returncode == 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("commits", nargs="+", help="two commits or more, compared in turn")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--cold", action="store_true")
    parser.add_argument("--cold-only", action="store_true", help="the first run only, no BTS")
    parser.add_argument("--cold-rounds", type=int, help="default: rounds - 1, at least 1")
    parser.add_argument("--llvm", action="store_true", help="also the seconds spent in LLVM")
    parser.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "opticap-speed")
    args = parser.parse_args()
    if len(args.commits) < 2:
        parser.error("give two commits or more")
    args.work.mkdir(parents=True, exist_ok=True)
    trees = {c: _worktree(c, args.work) for c in args.commits}
    if not args.cold_only:
        if not BTS.is_dir():
            sys.exit(f"the BTS take is not at {BTS}")
        for tree in trees.values():  # warm each tree's own cache
            _run(_TIME_BTS, str(tree), str(BTS), "1")
        for k in range(args.rounds):
            for commit, tree in trees.items():
                median, best = _run(_TIME_BTS, str(tree), str(BTS), str(args.repeats)).split()
                print(f"round {k + 1} {commit:>10}: BTS {median} frames/s median, {best} best")
    if args.cold or args.cold_only:
        rounds = args.cold_rounds or max(1, args.rounds - 1)
        for k in range(rounds):
            for commit, tree in trees.items():
                with tempfile.TemporaryDirectory() as cache:
                    env = {**os.environ, "NUMBA_CACHE_DIR": cache}
                    extra = ["llvm"] if args.llvm else []
                    wall, cpu, llvm = _run(_TIME_COLD, str(tree), *extra, env=env).split()
                in_llvm = f", {llvm} s in LLVM" if args.llvm else ""
                print(
                    f"round {k + 1} {commit:>10}: first run {wall} s, {cpu} s CPU{in_llvm}"
                    " (cold compile)"
                )


if __name__ == "__main__":
    main()
