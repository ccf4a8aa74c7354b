#!/usr/bin/env python3
"""Groups an Nsight Compute CSV (`benches/gpu/profile.sh`) by kernel name: launches, total and
mean GPU time, share of the step. Usage: python3 scripts/ncu_summary.py FILE.csv [--top N]."""
import csv
import sys
from collections import defaultdict


def main():
    path = sys.argv[1]
    top = int(sys.argv[sys.argv.index("--top") + 1]) if "--top" in sys.argv else 25
    rows = []
    with open(path, newline="") as f:
        lines = [l for l in f if l.startswith('"')]
    for r in csv.DictReader(lines):
        if r.get("Metric Name") != "gpu__time_duration.sum":
            continue
        name = r["Kernel Name"]
        grid = r.get("Grid Size", "")
        block = r.get("Block Size", "")
        ns = float(r["Metric Value"].replace(",", ""))
        rows.append((name, grid, block, ns))
    total = sum(r[3] for r in rows)
    by = defaultdict(lambda: [0, 0.0])
    for name, grid, block, ns in rows:
        key = name.split("(")[0][:60] + f" grid{grid} blk{block}"
        by[key][0] += 1
        by[key][1] += ns
    print(f"{path}: {len(rows)} kernels, {total / 1e6:.2f} ms of GPU time")
    print(f"{'ms':>8} {'%':>5} {'n':>5} {'us/launch':>9}  kernel")
    for key, (n, ns) in sorted(by.items(), key=lambda kv: -kv[1][1])[:top]:
        print(f"{ns / 1e6:8.2f} {100 * ns / total:5.1f} {n:5d} {ns / n / 1e3:9.1f}  {key}")


if __name__ == "__main__":
    main()
