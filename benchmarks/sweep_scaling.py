"""How the time of `mi-sdf sweep` grows with frames and workers.

Times the command end to end, as a user meets it (a fresh process: imports,
scene load, kernel tracing, for --workers the cluster start and each
worker's own load), for each number of frames and each way of running:
one process (Dr.Jit's pool on every core), --workers 1, --workers 2. The
modes take turns within each round, so the machine's noise hits them
alike; medians over the rounds. Then fits time = fixed + per_frame * frames
to each mode (least squares over the medians).

    .venv/bin/python benchmarks/sweep_scaling.py [--frames 4 8 16] [--rounds 3]
        [--resolution 128x96] [--spp 32] [--csv benchmarks/results/sweep_scaling.csv]
"""

import argparse
import csv
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENE = os.path.join(REPO, "scenes", "default.xml")
MI_SDF = os.path.join(os.path.dirname(sys.executable), "mi-sdf")
MODES = {"one process": [], "--workers 1": ["--workers", "1"], "--workers 2": ["--workers", "2"]}


def sweep_seconds(frames, mode, args, folder):
    out = os.path.join(folder, "frames")
    shutil.rmtree(out, ignore_errors=True)
    command = [MI_SDF, "sweep", SCENE, "--set",
               f"csg_part.sphere.radius=0.9:1.1:{frames}", "-o", out, "--spp",
               str(args.spp), "--resolution", args.resolution, "-q", *MODES[mode]]
    start = time.perf_counter()
    subprocess.run(command, check=True, capture_output=True)
    return time.perf_counter() - start


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, nargs="+", default=[4, 8, 16])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--resolution", default="128x96")
    p.add_argument("--spp", type=int, default=32)
    p.add_argument("--csv", default=os.path.join(REPO, "benchmarks", "results",
                                                 "sweep_scaling.csv"))
    args = p.parse_args()
    times = {(n, m): [] for n in args.frames for m in MODES}
    with tempfile.TemporaryDirectory() as folder:
        sweep_seconds(args.frames[0], "one process", args, folder)  # warm Dr.Jit's disk cache
        for r in range(args.rounds):
            for n in args.frames:
                for mode in MODES:
                    times[n, mode].append(sweep_seconds(n, mode, args, folder))
            print(f"round {r + 1}/{args.rounds} done", file=sys.stderr)
    medians = {k: statistics.median(v) for k, v in times.items()}
    print(f"mi-sdf sweep of scenes/default.xml at {args.resolution}, {args.spp} spp; "
          f"{os.cpu_count()} cores; medians of {args.rounds} rounds (seconds)")
    print(f"{'frames':>8}" + "".join(f"{m:>14}" for m in MODES))
    for n in args.frames:
        print(f"{n:>8}" + "".join(f"{medians[n, m]:>14.1f}" for m in MODES))
    fits = {}
    for mode in MODES:
        per_frame, fixed = np.polyfit(args.frames, [medians[n, mode] for n in args.frames], 1)
        fits[mode] = (fixed, per_frame)
        print(f"{mode:>14}: {fixed:5.1f} s fixed + {per_frame:5.2f} s per frame")
    os.makedirs(os.path.dirname(args.csv), exist_ok=True)
    with open(args.csv, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["frames", "mode", "median_s", "all_s"])
        for (n, mode), v in times.items():
            w.writerow([n, mode, f"{medians[n, mode]:.2f}", " ".join(f"{x:.2f}" for x in v)])


if __name__ == "__main__":
    main()
