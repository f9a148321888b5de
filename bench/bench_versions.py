"""Run one benchmark in two git revisions side by side, alternating rounds, in one run.

Issue 14 asks that ``bench/bench_mpc.py`` and ``bench/bench_train.py`` show no slowdown
beyond noise, "measured side by side with the pre-change commit in one run". This script
does that: it checks out both revisions as detached worktrees (``git worktree add
--detach``, reused when already there), and runs each revision's *own* benchmark script
with ``PYTHONPATH=<worktree>`` (and the worktree as working directory, so neither the
editable install nor the caller's checkout leaks in), round by round, alternating the
order within each round (base, head; head, base; ...), so that a shared machine's load
drifts bias neither revision. It prints one table: per metric the median over rounds for
each revision, their ratio head/base, the median of the per-round ratios ("paired": the two
runs of a round are back to back, so they share the machine's load) and the spread
(min-max over rounds). An even ``--rounds`` puts each revision first equally often.

How the numbers come back: the benchmark scripts of old revisions have no machine-readable
output, and a driver importing the old API would time different code than the script a
reader runs. So both revisions' scripts run unchanged and their printed tables are parsed
(the same parser for both; they print the same layout): ``bench_mpc.py``'s plain-text rows
(``controller median p90 p99 model qp "QP it" fallb "1st build" compile cached hit``) and
``bench_train.py``'s rich table (rows between box-drawing bars, whatever the border
style) plus its "first compiled step" line. A run whose output does not parse fails
loudly, with the output kept under ``--dir``.

    .venv/bin/python bench/bench_versions.py --base 97e9e0f --head HEAD --bench mpc --rounds 10
    .venv/bin/python bench/bench_versions.py --base 97e9e0f --bench train --rounds 12
        [--dir DIR] [--bench-args "..."] [--python PY] [--json FILE]

Each run's raw output is written to ``DIR/logs``. ``mpc`` runs ``--steps 300 --repeat 2``
and ``train`` ``--rounds 5 --steps 10 --threads 1`` by default (``--bench-args`` replaces
them). On this 2-core VM, shared with two background processes, one run takes about 22 s
(``mpc``: three controller builds in a fresh cache included) and about 16 s (``train``,
once the revision's compiled objective is cached; its first run compiles, 30-60 s more),
so ``--bench mpc --rounds 10`` (about 8 min) and ``--bench train --rounds 12`` (about 7 min)
fit in ten minutes each. Every revision gets its own TorchInductor cache
under ``DIR`` so that neither profits from the other's compiled kernels; the MPC benchmark
builds in a fresh cache each run by itself.

Not a test: numbers depend on the machine and its load (printed before and after).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

SCRIPTS = {"mpc": "bench/bench_mpc.py", "train": "bench/bench_train.py"}
DEFAULT_ARGS = {"mpc": "--steps 300 --repeat 2", "train": "--rounds 5 --steps 10 --threads 1"}
MPC_COLUMNS = (
    ("median", "ms"),
    ("p90", "ms"),
    ("p99", "ms"),
    ("model", "ms"),
    ("qp", "ms"),
    ("QP it", ""),
    ("fallbacks", ""),
    ("1st build", "s"),
    ("compile", "s"),
    ("cached start", "s"),
)
TRAIN_COLUMNS = (("ms/step", "ms"), ("best", "ms"), ("samples/s", ""))
_NUM = r"[-+]?\d[\d,]*(?:\.\d+)?(?:[eE][-+]?\d+)?"


def git(repo: Path, *args: str) -> str:
    return subprocess.run(
        ["git", "-C", str(repo), *args], check=True, capture_output=True, text=True
    ).stdout.strip()


def worktree(repo: Path, sha: str, root: Path) -> Path:
    """A detached worktree of ``sha`` under ``root`` (reused when it is already there)."""
    path = root / sha[:12]
    if path.exists():
        if git(path, "rev-parse", "HEAD") != sha:
            raise SystemExit(f"{path} exists but is not at {sha}")
        return path
    git(repo, "worktree", "add", "--detach", str(path), sha)
    return path


def _number(text: str) -> float:
    return float(text.replace(",", "").rstrip("sx"))


def parse_mpc(out: str) -> dict[str, float]:
    """Metrics of one ``bench_mpc.py`` run: ``"<controller> <column>"`` → value."""
    res: dict[str, float] = {}
    row = re.compile(rf"^(nominal|cadelac/\w+)\s+((?:{_NUM}s?\s+){{10}})(yes|NO)\b")
    for line in out.splitlines():
        m = row.match(line.strip())
        if not m:
            continue
        values = [_number(v) for v in m.group(2).split()]
        for (col, unit), v in zip(MPC_COLUMNS, values, strict=True):
            res[f"{m.group(1)} {col}" + (f" [{unit}]" if unit else "")] = v
    if "nominal median [ms]" not in res:
        raise ValueError("no nominal row in bench_mpc.py's output")
    for label in sorted({k.split()[0] for k in res} - {"nominal"}):
        res[f"{label} / nominal (median)"] = (
            res[f"{label} median [ms]"] / res["nominal median [ms]"]
        )
    return res


def parse_train(out: str) -> dict[str, float]:
    """Metrics of one ``bench_train.py`` run: ``"<variant> <column>"`` → value."""
    res: dict[str, float] = {}
    for line in out.splitlines():
        cells = [c.strip() for c in re.split(r"[│┃|]", line)]
        cells = [c for c in cells if c]
        if len(cells) != 6 or not re.fullmatch(_NUM, cells[1]):
            continue  # borders, the header, the title
        for (col, unit), v in zip(TRAIN_COLUMNS, cells[1:4], strict=True):
            res[f"{cells[0]} {col}" + (f" [{unit}]" if unit else "")] = _number(v)
    m = re.search(rf"first compiled step \(compilation included\): ({_NUM}) s", out)
    if m:
        res["first compiled step [s]"] = float(m.group(1))
    if not any(k.endswith("ms/step [ms]") for k in res):
        raise ValueError("no table rows in bench_train.py's output")
    return res


PARSERS: dict[str, Callable[[str], dict[str, float]]] = {"mpc": parse_mpc, "train": parse_train}


def run_once(
    bench: str, wt: Path, python: str, args: list[str], env_extra: dict[str, str], log: Path
) -> tuple[dict[str, float], float]:
    env = {**os.environ, "PYTHONPATH": str(wt), **env_extra}
    t0 = time.perf_counter()
    p = subprocess.run(
        [python, str(wt / SCRIPTS[bench]), *args],
        cwd=wt,
        env=env,
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t0
    log.write_text(p.stdout + "\n--- stderr ---\n" + p.stderr)
    if p.returncode != 0:
        raise SystemExit(f"{SCRIPTS[bench]} in {wt} failed (rc {p.returncode}); see {log}")
    try:
        return PARSERS[bench](p.stdout), wall
    except ValueError as e:
        raise SystemExit(f"{e}; see {log}") from e


def _fmt(v: float) -> str:
    return f"{v:,.0f}" if abs(v) >= 1000 else f"{v:.3f}" if abs(v) < 10 else f"{v:.1f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="revision to compare against")
    ap.add_argument("--head", default="HEAD")
    ap.add_argument("--bench", choices=sorted(SCRIPTS), required=True)
    ap.add_argument("--rounds", type=int, default=5, help="runs per revision, alternating")
    ap.add_argument("--bench-args", default=None, help="arguments of the benchmark script")
    ap.add_argument("--dir", type=Path, default=None, help="worktrees, caches and logs")
    ap.add_argument(
        "--repo",
        type=Path,
        default=Path(__file__).resolve().parents[1],
        help="where --base and --head are resolved (default: the checkout of this script)",
    )
    ap.add_argument("--python", default=sys.executable)
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    args = ap.parse_args(argv)
    root = args.dir or Path(tempfile.gettempdir()) / "cadelac_bench_versions"
    root.mkdir(parents=True, exist_ok=True)
    revs = {
        "base": git(args.repo, "rev-parse", "--verify", f"{args.base}^{{commit}}"),
        "head": git(args.repo, "rev-parse", "--verify", f"{args.head}^{{commit}}"),
    }
    trees = {k: worktree(args.repo, sha, root) for k, sha in revs.items()}
    bench_args = shlex.split(args.bench_args or DEFAULT_ARGS[args.bench])
    stamp = time.strftime("%Y%m%dT%H%M%S")
    logs = root / "logs"
    logs.mkdir(exist_ok=True)
    load0 = os.getloadavg()
    print(
        f"{SCRIPTS[args.bench]} {' '.join(bench_args)}: base {args.base} = {revs['base'][:10]}, "
        f"head {args.head} = {revs['head'][:10]}, {args.rounds} rounds, alternating; "
        f"load average {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}",
        flush=True,
    )
    results: dict[str, list[dict[str, float]]] = {"base": [], "head": []}
    walls: dict[str, list[float]] = {"base": [], "head": []}
    for r in range(args.rounds):
        for k in ("base", "head") if r % 2 == 0 else ("head", "base"):
            env = {"TORCHINDUCTOR_CACHE_DIR": str(root / f"inductor-{revs[k][:12]}")}
            log = logs / f"{stamp}-{args.bench}-{r}-{k}.log"
            res, wall = run_once(args.bench, trees[k], args.python, bench_args, env, log)
            results[k].append(res)
            walls[k].append(wall)
            key = next(iter(res))
            print(f"  round {r + 1} {k}: {wall:.0f} s, {key} = {_fmt(res[key])}", flush=True)
    load1 = os.getloadavg()
    keys = [k for k in results["base"][0] if all(k in res for res in results["head"])]
    width = max(len(k) for k in keys)
    hdr = (
        f"{'metric (median over rounds)':<{width}} {'base':>9} {'head':>9} {'head/base':>9} "
        f"{'paired':>7} "
        f"{'base min-max':>17} {'head min-max':>17}"
    )
    print(hdr)
    print("-" * len(hdr))
    table = {}
    for key in keys:
        b = [res[key] for res in results["base"]]
        h = [res[key] for res in results["head"]]
        mb, mh = statistics.median(b), statistics.median(h)
        ratio = mh / mb if mb else float("nan")
        per_round = [y / x for x, y in zip(b, h, strict=True) if x]
        paired = statistics.median(per_round) if per_round else float("nan")
        table[key] = {
            "base": mb,
            "head": mh,
            "ratio": ratio,
            "paired_ratio": paired,
            "base_all": b,
            "head_all": h,
        }
        print(
            f"{key:<{width}} {_fmt(mb):>9} {_fmt(mh):>9} {ratio:>9.3f} {paired:>7.3f} "
            f"{_fmt(min(b)) + '-' + _fmt(max(b)):>17} {_fmt(min(h)) + '-' + _fmt(max(h)):>17}"
        )
    print(
        f"wall per run: base {statistics.median(walls['base']):.0f} s, "
        f"head {statistics.median(walls['head']):.0f} s; load average at the end "
        f"{load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}; logs in {logs}"
    )
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "bench": args.bench,
                    "bench_args": bench_args,
                    "revisions": revs,
                    "rounds": args.rounds,
                    "load": [load0, load1],
                    "wall_s": walls,
                    "metrics": table,
                },
                indent=2,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
