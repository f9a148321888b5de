"""Run a small demo pipeline in two git revisions with the same seed and compare the numbers.

Issue 14 asks that "the demo's numbers are identical for the same seed, or differ only by
documented floating-point reordering". ``cadelac demo`` at its defaults (30 envs x 5
trajectories, the ``quick`` preset's 120 epochs, 4 controllers x 3 scenarios) takes far
too long for a side-by-side check, and its command line has no size options. So each
revision runs *its own* ``cadelac.demo.run_demo`` (collect, train, evaluate, compare) in a
subprocess with ``PYTHONPATH=<worktree>``, made small through run_demo's own size
arguments plus three module globals set before the call: the ``quick`` preset's entries
(``--epochs``, ``--max-train-windows``), ``DEMO_CONTROLLERS`` and ``DEMO_SCENARIOS``.
Everything else (seeds, configs, code paths) is the revision's own. At every demo size
training runs the eager objective (``compile: auto`` compiles only from
``AUTO_COMPILE_MIN_STEPS`` = 10,000 full batches; the demo's 120 epochs of 30 x 5 are about
8,000), so the compiled objective is not covered here.

Then it compares, between the two output folders:

* the collected dataset (every HDF5 dataset, bitwise, and the attributes but the
  ``created`` timestamp);
* the trained run's ``metrics.csv`` (every training and validation number, as the text
  written, wall-clock columns left out), ``train_results.json`` (likewise) and the model
  tensors of every checkpoint (bitwise);
* each ``eval/<controller>_<scenario>/eval_results.json``: the ``aggregate`` block, the
  per-episode metrics, solver statuses and the stored config, every value both revisions
  write but timings, wall-clock seconds and paths (a later revision may add keys, e.g.
  bootstrap ``intervals``; added keys are listed, not compared), exactly (JSON floats
  round-trip, so ``==`` is bitwise).

    .venv/bin/python bench/demo_identity.py --base 97e9e0f --head HEAD [--out /tmp/demo_id]
        [--envs 10 --trajs 2 --epochs 3 --max-train-windows 4096]
        [--controllers nominal,cadelac --scenarios chirp]

Worktrees are created (or reused) under ``OUT/trees`` as in ``bench_versions.py``; each
revision writes to ``OUT/<sha>`` and builds its C code in its own cache
(``CADELAC_CACHE_DIR=OUT/<sha>/cache``), so neither reuses the other's libraries. A
revision already run in ``OUT`` with the same settings is reused (``--force`` reruns it),
so ``A`` vs ``B`` then ``B`` vs ``C`` runs ``B`` once. ``--workers 1`` throughout.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_versions import git, worktree

DRIVER = """
import json, sys
from pathlib import Path
import cadelac, cadelac.demo as demo
from cadelac.training import config as tconfig
a = json.loads(sys.argv[1])
tconfig.PRESETS["quick"] = {**tconfig.PRESETS["quick"], "epochs": a["epochs"],
                            "max_train_windows": a["max_train_windows"]}
demo.DEMO_CONTROLLERS = tuple(a["controllers"])
demo.DEMO_SCENARIOS = tuple(a["scenarios"])
print("cadelac from", cadelac.__file__, flush=True)
rep = demo.run_demo(Path(a["out"]), envs=a["envs"], trajs=a["trajs"], workers=1,
                    eval_envs=a["eval_envs"], eval_trajs=a["eval_trajs"], force=True)
print("skipped:", getattr(rep, "skipped", None), "report:", rep.report, flush=True)
"""


def run_revision(wt: Path, out: Path, python: str, settings: dict[str, Any]) -> None:
    # A fresh output: the demo resumes a run directory it finds (with that run's config).
    shutil.rmtree(out / "demo", ignore_errors=True)
    (out / "done.json").unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    env = {
        **os.environ,
        "PYTHONPATH": str(wt),
        "CADELAC_CACHE_DIR": str(out / "cache"),
        "TORCHINDUCTOR_CACHE_DIR": str(out / "inductor"),
    }
    arg = json.dumps({**settings, "out": str(out / "demo")})
    with open(out / "demo.log", "w") as log:
        p = subprocess.run(
            [python, "-c", DRIVER, arg], cwd=wt, env=env, stdout=log, stderr=subprocess.STDOUT
        )
    if p.returncode != 0:
        raise SystemExit(f"demo in {wt} failed (rc {p.returncode}); see {out / 'demo.log'}")


def _h5(path: Path) -> dict[str, Any]:
    import h5py
    import numpy as np

    items: dict[str, Any] = {}
    with h5py.File(path, "r") as f:

        def visit(name: str, obj: Any) -> None:
            for k, v in obj.attrs.items():
                items[f"{name}@{k}"] = np.asarray(v)
            if isinstance(obj, h5py.Dataset):
                items[name] = obj[()]

        f.visititems(visit)
        for k, v in f.attrs.items():
            items[f"/@{k}"] = np.asarray(v)
    return items


def _same(a: Any, b: Any) -> bool:
    import numpy as np

    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    if a.dtype.kind in "fc":
        return a.tobytes() == b.tobytes()  # bitwise (NaN payloads included)
    return bool(np.array_equal(a, b))


def compare_h5(a: Path, b: Path, what: str, skip: tuple[str, ...] = ()) -> list[str]:
    da, db = _h5(a), _h5(b)
    notes = []
    for k in sorted(set(da) | set(db)):
        if any(s in k for s in skip):
            continue
        if k not in da or k not in db:
            notes.append(f"{what}: {k} only in {'head' if k in db else 'base'}")
        elif not _same(da[k], db[k]):
            notes.append(f"{what}: {k} differs")
    n = len(set(da) & set(db))
    left = f" ({', '.join(skip)} left out: a timestamp)" if skip else ""
    print(f"{what}: {n} common entries compared{left}, {len(notes)} differences")
    return notes


def _flat(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    if isinstance(d, list) and d and isinstance(d[0], dict):
        out = {}
        for i, v in enumerate(d):
            out.update(_flat(v, f"{prefix}[{i}]"))
        return out
    return {prefix: d}


def compare_json(a: Path, b: Path, what: str) -> list[str]:
    """Every value both files hold (lists as a whole), but wall-clock ones and paths."""
    fa, fb = _flat(json.loads(a.read_text())), _flat(json.loads(b.read_text()))
    skip = (*TIMING, "cadelac_version")
    keys = [k for k in sorted(set(fa) & set(fb)) if not any(t in k for t in skip)]
    notes = [f"{what}: {k}: base {fa[k]!r} head {fb[k]!r}" for k in keys if fa[k] != fb[k]]
    notes += [f"{what}: {k} only in base" for k in sorted(set(fa) - set(fb))]
    added = sorted({k.split(".")[0].split("[")[0] for k in set(fb) - set(fa)})
    extra = f"; head adds {added} (not compared)" if added else ""
    print(f"{what}: {len(keys)} values compared, {len(notes)} differences{extra}")
    return notes


TIMING = ("seconds", "samples_per_s", "wall", "timing", "run_dir", "path")


def compare_csv(a: Path, b: Path, what: str) -> list[str]:
    """Every column but wall-clock ones, cell by cell, as the text written (repr of floats)."""
    ra = list(csv.DictReader(a.read_text().splitlines()))
    rb = list(csv.DictReader(b.read_text().splitlines()))
    notes, n = [], 0
    if len(ra) != len(rb):
        notes.append(f"{what}: {len(ra)} rows in base, {len(rb)} in head")
    for i, (x, y) in enumerate(zip(ra, rb, strict=False)):
        for k in x:
            if any(t in k for t in TIMING):
                continue
            n += 1
            if x[k] != y.get(k):
                notes.append(f"{what}: row {i} {k}: base {x[k]} head {y.get(k)}")
    print(f"{what}: {n} cells compared (wall-clock columns left out), {len(notes)} differences")
    return notes


def compare_flat_json(a: Path, b: Path, what: str) -> list[str]:
    fa, fb = _flat(json.loads(a.read_text())), _flat(json.loads(b.read_text()))
    keys = [k for k in sorted(set(fa) & set(fb)) if not any(t in k for t in TIMING)]
    notes = [f"{what}: {k}: base {fa[k]!r} head {fb[k]!r}" for k in keys if fa[k] != fb[k]]
    notes += [f"{what}: {k} only in base" for k in sorted(set(fa) - set(fb))]
    added = sorted(set(fb) - set(fa))
    extra = f"; head adds {added}" if added else ""
    print(f"{what}: {len(keys)} values compared, {len(notes)} differences{extra}")
    return notes


def _state(path: Path) -> dict[str, Any]:
    import torch

    ck = torch.load(path, map_location="cpu", weights_only=False)
    while isinstance(ck, dict) and not all(torch.is_tensor(v) for v in ck.values()):
        ck = ck.get("model", ck.get("state_dict"))  # {"model": {"state_dict": ...}}
    if not isinstance(ck, dict):
        raise ValueError(f"{path}: no model state_dict found")
    return ck


def compare(base: Path, head: Path) -> list[str]:
    import torch

    notes = compare_h5(base / "dataset.h5", head / "dataset.h5", "dataset", ("@created",))
    run_a, run_b = base / "run", head / "run"
    notes += compare_csv(run_a / "metrics.csv", run_b / "metrics.csv", "run/metrics.csv")
    notes += compare_flat_json(
        run_a / "train_results.json", run_b / "train_results.json", "run/train_results.json"
    )
    for pa in sorted((run_a / "checkpoints").glob("*.pt")):
        sa, sb = _state(pa), _state(run_b / "checkpoints" / pa.name)
        diff = [
            k
            for k in sa
            if k not in sb or not (torch.is_tensor(sa[k]) and torch.equal(sa[k], sb[k]))
        ]
        print(f"run/checkpoints/{pa.name}: {len(sa)} model tensors compared, {len(diff)} differ")
        notes += [f"run/checkpoints/{pa.name}: {k} differs" for k in diff]
    for d in sorted((base / "eval").iterdir()):
        notes += compare_json(
            d / "eval_results.json",
            head / "eval" / d.name / "eval_results.json",
            f"eval/{d.name}",
        )
    return notes


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True)
    ap.add_argument("--head", default="HEAD")
    ap.add_argument("--out", type=Path, default=Path("/tmp/demo_identity"))
    ap.add_argument("--repo", type=Path, default=Path(__file__).resolve().parents[1])
    ap.add_argument("--python", default=sys.executable)
    ap.add_argument("--envs", type=int, default=10, help="10: one validation env")
    ap.add_argument("--trajs", type=int, default=2)
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--max-train-windows", type=int, default=4096, help="0: all")
    ap.add_argument("--eval-envs", type=int, default=1, help="the demo's: 2")
    ap.add_argument(
        "--controllers", default="nominal,cadelac", help="the demo's: nominal,ekf,cadelac,oracle"
    )
    ap.add_argument("--scenarios", default="chirp", help="the demo's: chirp,lemniscate,pick-place")
    ap.add_argument("--force", action="store_true", help="rerun a revision already run in OUT")
    args = ap.parse_args(argv)
    settings = {
        "envs": args.envs,
        "trajs": args.trajs,
        "epochs": args.epochs,
        "max_train_windows": args.max_train_windows,
        "controllers": args.controllers.split(","),
        "scenarios": args.scenarios.split(","),
        "eval_envs": args.eval_envs,
        "eval_trajs": 1,
    }
    outs = {}
    for k in ("base", "head"):
        sha = git(args.repo, "rev-parse", "--verify", f"{getattr(args, k)}^{{commit}}")
        outs[k] = args.out / sha[:12]
        done = outs[k] / "done.json"
        if done.is_file() and json.loads(done.read_text()) == settings and not args.force:
            print(f"{k} {sha[:12]}: reusing {outs[k]}", flush=True)
            continue
        wt = worktree(args.repo, sha, args.out / "trees")
        print(f"{k} {sha[:12]}: running the small demo → {outs[k]}", flush=True)
        run_revision(wt, outs[k], args.python, settings)
        done.write_text(json.dumps(settings))
    notes = compare(outs["base"] / "demo", outs["head"] / "demo")
    print("IDENTICAL" if not notes else f"{len(notes)} differences:")
    for n in notes[:200]:
        print("  " + n)
    return 0 if not notes else 1


if __name__ == "__main__":
    sys.exit(main())
