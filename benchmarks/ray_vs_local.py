"""The same runs on the local executor and on Ray give the same store, up to timings and placement.

    pip install -e '.[ray]'
    python benchmarks/ray_vs_local.py [--out DIR] [-- RUN_FLAGS ...]   # default: classic, preset smoke

Runs `viac-bench run RUN_FLAGS` twice into fresh stores under --out (benchmarks/results/ray_vs_local):
once with the local executor, once with `--executor ray` (a Ray instance of its own on this machine,
listening on 127.0.0.1 only, unless RUN_FLAGS give `--ray-address`), then compares every table of the two
stores without the columns that record when or where a run ran
(`viac_bench.results.store.TIMING_COLUMNS`). Prints
the wall time of each and the first difference, if any; exit status 0 only when the stores are equal.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def _differences(a: dict, b: dict) -> list[str]:
    """Per table: how many rows differ, and in which fields (provenance compared key by key)."""
    out = []
    for table in a:
        if len(a[table]) != len(b[table]):
            out.append(f"{table}: {len(a[table])} rows locally, {len(b[table])} on ray")
            continue
        fields: dict[str, int] = {}
        for x, y in zip(a[table], b[table], strict=True):
            for k in x:
                if x[k] == y.get(k):
                    continue
                if isinstance(x[k], dict) and isinstance(y.get(k), dict):
                    for sub in sorted(set(x[k]) | set(y[k])):
                        if x[k].get(sub) != y[k].get(sub):
                            fields[f"{k}.{sub}"] = fields.get(f"{k}.{sub}", 0) + 1
                else:
                    fields[k] = fields.get(k, 0) + 1
        if fields:
            what = ", ".join(f"{k} differs in {n} row(s)" for k, n in sorted(fields.items()))
            out.append(f"{table}: {what}")
    return out


def main() -> int:
    from viac_bench.results.store import contents_without_timings

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "ray_vs_local")
    p.add_argument("--compare-only", action="store_true", help="only compare the stores already under --out")
    p.add_argument("run_flags", nargs="*", help="flags of `viac-bench run` (after --)")
    args = p.parse_args()
    flags = args.run_flags or ["--suite", "classic", "--preset", "smoke"]
    exe = Path(sys.executable).with_name("viac-bench")
    if not args.compare_only:
        shutil.rmtree(args.out, ignore_errors=True)
    stores = {}
    for name, extra in (("local", []), ("ray", ["--executor", "ray"])):
        store = args.out / name / "results.db"
        if args.compare_only:
            stores[name] = contents_without_timings(store)
            continue
        cmd = [str(exe), "run", *flags, "--no-probe", "--store", str(store), *extra]
        print("+", " ".join(cmd), flush=True)
        t0 = time.time()
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        (args.out / name / "run.log").write_text(proc.stdout + proc.stderr)
        lines = [line for line in proc.stdout.splitlines() if line.startswith(("plan:", "summary:", "ray "))]
        print("\n".join(f"  {line}" for line in lines))
        print(f"  {name}: exit {proc.returncode}, {time.time() - t0:.0f} s wall", flush=True)
        if proc.returncode != 0:
            print(proc.stdout[-3000:] + proc.stderr[-3000:])
            return 1
        stores[name] = contents_without_timings(store)
    local, ray = stores["local"], stores["ray"]
    diffs = _differences(local, ray)
    counts = ", ".join(f"{len(rows)} {table}" for table, rows in local.items())
    if not diffs:
        print(f"identical up to timings and placement: {counts}")
        return 0
    print(f"DIFFERENT ({counts} locally):\n  " + "\n  ".join(diffs))
    return 1


if __name__ == "__main__":
    sys.exit(main())
