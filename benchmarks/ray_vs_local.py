"""The same runs on the local executor and on Ray give the same store, up to timings and placement.

    pip install -e '.[ray]'
    python benchmarks/ray_vs_local.py [--out DIR] [-- RUN_FLAGS ...]   # default: classic, preset smoke

Runs `viac-bench run RUN_FLAGS` twice into fresh stores under --out (benchmarks/results/ray_vs_local):
once with the local executor, once with `--executor ray` (a Ray instance of its own on this machine,
listening on 127.0.0.1 only, unless RUN_FLAGS give `--ray-address`), then compares every table of the two
stores without the columns that record when or where a run ran (`viac_bench.store.TIMING_COLUMNS`). Prints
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


def _first_difference(a: dict, b: dict) -> str | None:
    for table in a:
        if len(a[table]) != len(b[table]):
            return f"{table}: {len(a[table])} rows locally, {len(b[table])} on ray"
        for x, y in zip(a[table], b[table], strict=True):
            if x != y:
                keys = sorted(k for k in x if x[k] != y.get(k))
                return f"{table}: first differing row differs in {keys}: {x} != {y}"
    return None


def main() -> int:
    from viac_bench.store import contents_without_timings

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "ray_vs_local")
    p.add_argument("run_flags", nargs="*", help="flags of `viac-bench run` (after --)")
    args = p.parse_args()
    flags = args.run_flags or ["--suite", "classic", "--preset", "smoke"]
    exe = Path(sys.executable).with_name("viac-bench")
    shutil.rmtree(args.out, ignore_errors=True)
    stores = {}
    for name, extra in (("local", []), ("ray", ["--executor", "ray"])):
        store = args.out / name / "results.db"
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
    diff = _first_difference(local, ray)
    counts = ", ".join(f"{len(rows)} {table}" for table, rows in local.items())
    if diff is None:
        print(f"identical up to timings and placement: {counts}")
        return 0
    print(f"DIFFERENT ({counts} locally): {diff}")
    return 1


if __name__ == "__main__":
    sys.exit(main())
