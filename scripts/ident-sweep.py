#!/usr/bin/env python3
"""Sweeps `usv identify` over truth boats: the samples of docs/identification.md.

Each point is `usv sim --scenario ident` on a truth boat set with `--set
world.hull.*` and `world.thrusters.time_constant_s`, then `usv identify` on
the estimator's state in that log; the identified m11, m22, m33, d11, d22,
d33 and thruster lag are compared with the truth's totals against the floors
(10 %; m22 and d22 20 %). Standard library only (Python 3.11+); minutes of a
release build, so not part of the tests.

Two ways to build a truth:
  --mode nominal  multiply the default boat's totals (m11 65.5, m22 142.5,
                  m33 44.5, d11 77.6, d22 142.5, d33 44.5, lag 0.1 s) and
                  split each mass into the ident truth's rigid and added
                  parts (the tables' "script seeds");
  --mode fields   multiply every `world.hull` field of the ident truth on
                  its own (rigid and added masses apart, quadratic
                  dampings; with --couplings also m23, d23, d32) and its
                  thruster time constant (or --lag-base).
Samples: uniform multipliers in [0.6, 1.4], random corners (0.6 or 1.4),
or, in nominal mode, all 128 corners once. World seed: 100 * seed + point.

  python3 scripts/ident-sweep.py --sample corners --n 24 --seed 1
  python3 scripts/ident-sweep.py --sample all-corners --seed 31
  python3 scripts/ident-sweep.py --mode fields --sample corners --n 32 --seed 4 --couplings
"""

import argparse
import os
import random
import subprocess
import sys
import tempfile
import tomllib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
KEYS = ["m11_kg", "m22_kg", "m33_kg_m2", "d11_n_s_m", "d22_n_s_m", "d33_n_m_s", "thruster_tau_s"]
FLOOR = [0.10, 0.20, 0.10, 0.10, 0.20, 0.10, 0.10]
NOMINAL = [65.5, 142.5, 44.5, 77.6, 142.5, 44.5, 0.1]
FIELDS = [
    "rigid_mass_kg", "yaw_inertia_kg_m2", "added_mass_surge_kg", "added_mass_sway_kg",
    "added_inertia_yaw_kg_m2", "d11_n_s_m", "d22_n_s_m", "d33_n_m_s",
    "d11q_n_s2_m2", "d22q_n_s2_m2", "d33q_n_m_s2",
]
COUPLINGS = ["added_mass_sway_yaw_kg_m", "d23_n_s", "d32_n_s"]


def sample(args, rng):
    """The multipliers of every point, drawn in the order the docs' seeds used."""
    names = KEYS if args.mode == "nominal" else FIELDS + ["lag"] + (COUPLINGS if args.couplings else [])
    if args.sample == "all-corners":
        if args.mode != "nominal":
            sys.exit("--sample all-corners needs --mode nominal (2^7 corners)")
        return [dict(zip(names, [1.4 if (i >> b) & 1 else 0.6 for b in range(7)])) for i in range(128)]
    draw = (lambda: rng.choice([0.6, 1.4])) if args.sample == "corners" else (lambda: round(rng.uniform(0.6, 1.4), 2))
    return [{n: draw() for n in names} for _ in range(args.n)]


def truth(args, m, hull, lag0):
    """(--set assignments, truth totals in KEYS order) for multipliers m."""
    if args.mode == "nominal":
        t = [b * m[k] for b, k in zip(NOMINAL, KEYS)]
        rigid = min(hull["rigid_mass_kg"], 0.9 * t[0], 0.9 * t[1])
        iz = min(hull["yaw_inertia_kg_m2"], 0.5 * t[2])
        h = {
            "rigid_mass_kg": rigid, "added_mass_surge_kg": t[0] - rigid,
            "added_mass_sway_kg": t[1] - rigid, "yaw_inertia_kg_m2": iz,
            "added_inertia_yaw_kg_m2": t[2] - iz,
            "d11_n_s_m": t[3], "d22_n_s_m": t[4], "d33_n_m_s": t[5],
        }
        lag = t[6]
    else:
        h = {f: hull[f] * m[f] for f in m if f != "lag"}
        lag = lag0 * m["lag"]
        t = [
            h["rigid_mass_kg"] + h["added_mass_surge_kg"],
            h["rigid_mass_kg"] + h["added_mass_sway_kg"],
            h["yaw_inertia_kg_m2"] + h["added_inertia_yaw_kg_m2"],
            h["d11_n_s_m"], h["d22_n_s_m"], h["d33_n_m_s"], lag,
        ]
    sets = [f"world.hull.{k}={v}" for k, v in h.items()] + [f"world.thrusters.time_constant_s={lag}"]
    return sets, t


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--usv", default=str(ROOT / "target" / "release" / "usv"))
    ap.add_argument("--mode", choices=["nominal", "fields"], default="nominal")
    ap.add_argument("--sample", choices=["uniform", "corners", "all-corners"], default="uniform")
    ap.add_argument("--n", type=int, default=24, help="points (not with all-corners)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--lag-base", type=float, help="fields mode: the lag the multiplier scales (default: the truth's)")
    ap.add_argument("--couplings", action="store_true", help="fields mode: scale m23, d23, d32 too")
    ap.add_argument("--out", help="keep the run folders here (default: a temporary folder, removed)")
    args = ap.parse_args()
    if args.out:
        return sweep(args, Path(args.out))
    with tempfile.TemporaryDirectory(prefix="ident-sweep-") as tmp:
        return sweep(args, Path(tmp))


def sweep(args, out):
    """Flies and identifies every point of `args` with run folders under `out`; 1 on a miss."""
    scenario = tomllib.loads((ROOT / "autopilot" / "usv" / "scenarios" / "ident.toml").read_text())
    hull = scenario["world"]["hull"]
    lag0 = args.lag_base or scenario["world"].get("thrusters", {}).get("time_constant_s", 0.15)
    points = sample(args, random.Random(args.seed))

    def run(i):
        sets, t = truth(args, points[i], hull, lag0)
        d = out / f"point-{i}"
        cmd = [args.usv, "sim", "--scenario", "ident", "--out", str(d), "--set", f"world.seed={100 * args.seed + i}"]
        for s in sets:
            cmd += ["--set", s]
        sim = subprocess.run(cmd, capture_output=True, text=True)
        if sim.returncode not in (0, 1):
            return i, None, f"sim failed: {sim.stderr.strip()[-200:]}"
        ident = subprocess.run(
            [args.usv, "identify", str(d / "run.csv"), "--out", str(d / "vessel.toml")],
            capture_output=True, text=True,
        )
        if ident.returncode != 0:
            return i, None, f"refused: {(ident.stderr.strip().splitlines() or ['?'])[-1][:200]}"
        v = tomllib.loads((d / "vessel.toml").read_text())["pipeline"]["model"]
        return i, [v[k] / x - 1.0 for k, x in zip(KEYS, t)], None

    with ThreadPoolExecutor(args.jobs) as ex:
        results = list(ex.map(run, range(len(points))))
    misses, worst = 0, (0.0, -1)
    for i, err, why in results:
        mult = " ".join(f"{k.split('_')[0]}={v}" for k, v in points[i].items())
        if err is None:
            misses += 1
            print(f"point {i} ({mult}): {why}")
            continue
        share = max(abs(e) / f for e, f in zip(err, FLOOR))
        worst = max(worst, (share, i))
        bad = [f"{k} {100 * e:+.1f} %" for k, e, f in zip(KEYS, err, FLOOR) if abs(e) > f]
        if bad:
            misses += 1
            print(f"point {i} ({mult}): missed {', '.join(bad)}")
    print(f"{len(points) - misses} of {len(points)} meet the floor; the worst uses "
          f"{100 * worst[0]:.0f} % of a floor (point {worst[1]})")
    return 1 if misses else 0


if __name__ == "__main__":
    sys.exit(main())
