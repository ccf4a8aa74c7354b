#!/usr/bin/env python3
"""Kernel launches of one learning step, per phase and kernel kind.

Reads the stderr of `fpmem bench update --phases --steps 1` run with `FPMEM_MARKS=1` and
CubeCL's kernel log on stderr (a `cubecl.toml` in the working directory with
`[profiling.logger]`, `level = "minimal"`, `stderr = true`), and counts the kernels launched
between the marks of the last profiled step (`[fpmem mark] start` … `[fpmem mark] polyak`).
Launch counts do not depend on the tensor sizes (except through the window length L), so the
count on WGPU over llvmpipe on a CPU box is the count on CUDA:

    printf '[profiling.logger]\\nlevel = "minimal"\\nstderr = true\\n' > cubecl.toml
    FPMEM_MARKS=1 fpmem bench update --backend wgpu --preset small --agent fb-gru \\
        --window 8 --warmup 1 --steps 1 --phases 2> step.log
    python3 scripts/launches.py step.log [--top 25]
"""
import argparse
import collections
import re


def kind(line):
    """A short name for one `Executing …` line."""
    k = line.split("Executing", 1)[1].strip()
    k = re.sub(r" \| (Wgpu|Cuda)Runtime.*", "", k)
    if k.startswith("MatmulEntry"):
        fam = re.search(r"(\w+MatmulFamily)", k)
        return "Matmul " + (fam.group(1) if fam else "")
    return k


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("log")
    ap.add_argument("--top", type=int, default=25)
    args = ap.parse_args()
    step = None  # list of (phase, kind) of the current profiled step
    for line in open(args.log, errors="replace"):
        if line.startswith("[fpmem mark] "):
            name = line.split("] ", 1)[1].strip()
            if name == "start":
                step, pending = [], []
                continue
            if step is not None:
                step.extend((name, k) for k in pending)
                pending = []
        elif "Executing" in line and step is not None:
            pending.append(kind(line))
    if step is None:
        raise SystemExit("no `[fpmem mark] start` in the log (FPMEM_MARKS=1 and --phases?)")
    per_phase = collections.Counter(p for p, _ in step)
    per_kind = collections.Counter(k for _, k in step)
    print(f"{len(step)} launches in the step")
    print("\nper phase:")
    for p, n in per_phase.items():
        print(f"  {n:6d}  {p}")
    print("\nper kernel:")
    for k, n in per_kind.most_common(args.top):
        print(f"  {n:6d}  {k}")
    print("\nper phase and kernel:")
    for p in per_phase:
        c = collections.Counter(k for q, k in step if q == p)
        print(f"  {p}: " + ", ".join(f"{k} {n}" for k, n in c.most_common(8)))


if __name__ == "__main__":
    main()
