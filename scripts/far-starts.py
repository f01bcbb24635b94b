#!/usr/bin/env python3
"""Far starts: how long the CG takes to come within 0.5 m of p_d(t).

Flies `usv sim --scenario NAME` from starts on a grid of distances from
p_d(0), bearings and headings (`--set initial.*`), and reports the last time
the CG error was above 0.5 m (the far-start floor asks <= 25 s), the worst
starts and every start over the floor. Starts whose run touched the shore
(harbor's quay lies between some of them and the path) are counted apart.
Standard library only (Python 3.11+); seconds to minutes of a release build.

  python3 scripts/far-starts.py --scenario circle --rate 5
  python3 scripts/far-starts.py --scenario circle --bearings 16:29:2 --headings=-12:13:4 --distances 25
"""

import argparse
import csv
import math
import os
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FLOOR_S = 25.0
NEAR_M = 0.5


def span(text):
    """`a:b:step` (degrees, b exclusive) as a list."""
    a, b, step = (int(x) for x in text.split(":"))
    return list(range(a, b, step))


def start_point(usv, name, folder):
    """p_d(0) of scenario `name`, as `usv sim` itself samples it (the first row of a one-tick run)."""
    subprocess.run([usv, "sim", "--scenario", name, "--duration", "0.02", "--out", str(folder)],
                   capture_output=True)
    with open(folder / "run.csv") as f:
        row = next(csv.DictReader(f))
    return float(row["ref_north_m"]), float(row["ref_east_m"])


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--usv", default=str(ROOT / "target" / "release" / "usv"))
    ap.add_argument("--scenario", action="append", help="harbor, circle (default both)")
    ap.add_argument("--distances", default="10,18,25", help="m, comma separated")
    ap.add_argument("--bearings", default="0:360:20", help="deg from p_d(0), a:b:step")
    ap.add_argument("--headings", default="0:360:45", help="deg, a:b:step")
    ap.add_argument("--rate", type=float, help="LOOP_RATE_HZ (default: the scenario's)")
    ap.add_argument("--seed", type=int, help="world seed (default: the scenario's)")
    ap.add_argument("--set", action="append", default=[], help="more `usv sim --set KEY=VALUE`")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", help="keep the run folders here (default: a temporary folder, removed)")
    args = ap.parse_args()
    if args.out:
        return sweep(args, Path(args.out))
    with tempfile.TemporaryDirectory(prefix="far-starts-") as tmp:
        return sweep(args, Path(tmp))


def sweep(args, out):
    """Flies every start of `args` with run folders under `out`; 1 if one is over the floor."""
    out.mkdir(parents=True, exist_ok=True)
    cases = [
        (sc, d, b, h)
        for sc in args.scenario or ["harbor", "circle"]
        for d in (float(x) for x in args.distances.split(","))
        for b in span(args.bearings)
        for h in span(args.headings)
    ]
    origins = {sc: start_point(args.usv, sc, out / f"{sc}-start") for sc in {c[0] for c in cases}}

    def run(case):
        sc, d, b, h = case
        n0, e0 = origins[sc]
        n, e = n0 + d * math.cos(math.radians(b)), e0 + d * math.sin(math.radians(b))
        folder = out / f"{sc}-{d:g}-{b}-{h}"
        cmd = [args.usv, "sim", "--scenario", sc, "--duration", "60", "--out", str(folder),
               "--set", f"initial.north_m={n}", "--set", f"initial.east_m={e}", "--set", f"initial.psi_deg={h}"]
        if args.rate:
            cmd += ["--set", f"pipeline.params.loop_rate_hz={args.rate}"]
        if args.seed is not None:
            cmd += ["--set", f"world.seed={args.seed}"]
        for s in args.set:
            cmd += ["--set", s]
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode not in (0, 1):
            return case, None, False, p.stderr.strip()[-200:]
        with open(folder / "run.csv") as f:
            rows = list(csv.DictReader(f))
        last = max((float(r["t_s"]) for r in rows if float(r["cg_error_m"]) > NEAR_M), default=0.0)
        touched = any(int(r["contacts"]) > 0 for r in rows)
        return case, last, touched, None

    with ThreadPoolExecutor(args.jobs) as ex:
        results = list(ex.map(run, cases))
    # A start inside a shore obstacle is refused by `usv sim` (the hull
    # cannot be placed there): not a failure of the run-in, counted apart.
    errors = [r for r in results if r[1] is None]
    on_land = [r for r in errors if "overlaps shore obstacle" in r[3]]
    failed = [r for r in errors if "overlaps shore obstacle" not in r[3]]
    for case, _, _, why in failed:
        print(f"{case}: {why}")
    over_floor = 0
    for sc in sorted(origins):
        free = sorted((r for r in results if r[0][0] == sc and r[1] is not None and not r[2]), key=lambda r: -r[1])
        if not free:
            continue
        shore = sum(1 for r in results if r[0][0] == sc and r[2])
        land = sum(1 for r in on_land if r[0][0] == sc)
        over = sum(1 for r in free if r[1] > FLOOR_S)
        over_floor += over
        print(f"{sc}: {len(free)} starts in open water, median {free[len(free) // 2][1]:.1f} s, "
              f"worst {free[0][1]:.2f} s; {over} over {FLOOR_S:g} s; {shore} touched the shore"
              + (f"; {land} inside the shore (not flown)" if land else ""))
        for (_, d, b, h), t, _, _ in free[:5]:
            print(f"  {d:g} m at bearing {b} deg, heading {h} deg: {t:.2f} s")
    if args.out:
        print(f"run folders in {out}")
    return 1 if failed or over_floor else 0

if __name__ == "__main__":
    sys.exit(main())
