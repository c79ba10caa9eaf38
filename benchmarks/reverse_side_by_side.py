"""The CSG part's reverse-mode pass over its primal render, this checkout
against another one, side by side: each round runs one process per checkout,
in turn, so that both see the same machine. The ratios of single runs move
by 0.1-0.3 on the shared machine; a change of a few % shows only so.

    .venv/bin/python benchmarks/reverse_side_by_side.py --against ../before
        [--rounds 8] [--passes 9] [--size 120]

``--against``: a checkout with its own ``.venv`` (``./run.sh test`` makes
one), e.g. ``git worktree add ../before <commit>``. Each process loads
``benchmarks/differentiable.py``'s "csg sdf_prb, 1 param" (16 spp), warms
up twice, then times ``--passes`` primal renders and reverse passes
(``dr.backward``) and reports their medians (wall and CPU seconds).
Prints each round, then per checkout the median over rounds of the wall
and CPU ratios.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
CONFIG = "csg sdf_prb, 1 param"


def child(size, passes):
    # (The benchmark of the checkout this process runs in: its cwd.)
    sys.path.insert(0, os.path.join(os.getcwd(), "benchmarks"))
    import differentiable as bench
    setup = bench.Setup(CONFIG, (size, 16))
    for _ in range(2):
        setup.primal()
        setup.enable()
        setup.grad()
    primal, reverse = [], []
    for _ in range(passes):
        primal.append(bench.timed(setup.primal))
        setup.enable()
        setup.grad()
        reverse.append(setup.reverse)
    med = {k: statistics.median(x[i] for x in runs)
           for k, i, runs in (("primal", 0, primal), ("primal_cpu", 1, primal),
                              ("reverse", 0, reverse), ("reverse_cpu", 1, reverse))}
    print("RESULT " + json.dumps(med))


def run(checkout, size, passes):
    python = os.path.join(checkout, ".venv", "bin", "python")
    script = os.path.join(checkout, "benchmarks", "reverse_side_by_side.py")
    if not os.path.exists(script):  # (a checkout from before this script)
        script = os.path.abspath(__file__)
    proc = subprocess.run([python, script, "--child", "--size", str(size),
                           "--passes", str(passes)], capture_output=True, text=True,
                          cwd=checkout, env={**os.environ, "PYTHONPATH": checkout})
    lines = [x for x in proc.stdout.splitlines() if "RESULT " in x]
    if proc.returncode != 0 or not lines:
        sys.exit(f"reverse_side_by_side: the run in {checkout} failed:\n{proc.stderr[-2000:]}")
    return json.loads(lines[-1].split("RESULT ", 1)[1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--against", help="the other checkout (with its own .venv)")
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--passes", type=int, default=9)
    ap.add_argument("--size", type=int, default=120, help="image height (width 4/3 of it)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    for name in ("rounds", "passes", "size"):
        if getattr(args, name) < 1:
            ap.error(f"--{name} must be at least 1")
    if args.child:
        return child(args.size, args.passes)
    if not args.against or not os.path.exists(os.path.join(args.against, ".venv")):
        ap.error("--against must name a checkout with its own .venv")
    checkouts = {"this": os.path.dirname(HERE), "against": os.path.abspath(args.against)}
    ratios = {k: [] for k in checkouts}
    for r in range(args.rounds):
        for name, path in checkouts.items():
            m = run(path, args.size, args.passes)
            ratios[name].append((m["reverse"] / m["primal"], m["reverse_cpu"] / m["primal_cpu"]))
            print(f"round {r + 1}/{args.rounds} {name:8s} primal {m['primal'] * 1e3:6.1f} ms, "
                  f"reverse {m['reverse'] * 1e3:6.1f} ms: {ratios[name][-1][0]:.3f} "
                  f"(CPU {ratios[name][-1][1]:.3f})", flush=True)
    for name, path in checkouts.items():
        print(f"{name} ({path}): reverse / primal, median over rounds "
              f"{statistics.median(x[0] for x in ratios[name]):.3f} "
              f"(CPU {statistics.median(x[1] for x in ratios[name]):.3f})")


if __name__ == "__main__":
    main()
