"""Single-thread steps/s of the Python reference popgym 1.0.7, for BENCHMARKS.md.

Run in a scratch virtual environment with the reference installed from PyPI:
    python3 -m venv /tmp/venv-popgym && /tmp/venv-popgym/bin/pip install popgym==1.0.7
    /tmp/venv-popgym/bin/python benches/popgym_reference/steps.py
Prints one JSON line per environment: {"env", "steps_per_s"}. Same protocol as
`cargo bench --bench envs`: a fixed 64-bit-LCG action sequence (not timed), reset on episode end.
"""
import json
import time

import numpy as np
import popgym.envs as pe

ENVS = {
    "StatelessCartPoleHard": "PositionOnlyCartPoleHard",
    "NoisyStatelessCartPoleHard": "NoisyPositionOnlyCartPoleHard",
    "StatelessPendulumHard": "PositionOnlyPendulumHard",
    "NoisyStatelessPendulumHard": "NoisyPositionOnlyPendulumHard",
    "RepeatPreviousHard": "RepeatPreviousHard",
}
STEPS = 100_000


def actions(discrete, n):
    x = 20240601
    out = []
    for _ in range(1024):
        x = (x * 6364136223846793005 + 1442695040888963407) % 2**64
        u = x >> 32
        if discrete:
            out.append(u % n)
        else:
            out.append(np.array([((u % 321) - 160.0) / 80.0], dtype=np.float32))
    return out


for ours, cls in ENVS.items():
    env = getattr(pe, cls)()
    space = env.action_space
    discrete = hasattr(space, "n")
    acts = actions(discrete, space.n if discrete else 0)
    env.reset(seed=0)
    best = 0.0
    for _ in range(3):
        t0 = time.perf_counter()
        for i in range(STEPS):
            _, _, term, trunc, _ = env.step(acts[i % 1024])
            if term or trunc:
                env.reset()
        best = max(best, STEPS / (time.perf_counter() - t0))
    print(json.dumps({"env": ours, "steps_per_s": round(best)}), flush=True)
