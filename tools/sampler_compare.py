#!/usr/bin/env python3
"""Optuna's samplers on the three objectives of checkup's sampler comparison.

Mean best value (minimised) over SEEDS seeds x TRIALS trials for Optuna's default TPESampler
(multivariate TPE with the constant liar in Optuna 5), its univariate TPE and random search.
The objectives are the same functions as `sampler_comparison` in src/tune/tpe.rs; that test
runs checkup's samplers on them with the same budget, and its committed bounds are Optuna's
figures from this script.

    pip install optuna          # 5.1 was used for the README figures
    python3 tools/sampler_compare.py [--seeds 20] [--trials 50] [--json out.json]
"""
import argparse
import json
import math
import sys

import optuna

optuna.logging.set_verbosity(optuna.logging.WARNING)

HARTMANN_A = [
    [10, 3, 17, 3.5, 1.7, 8],
    [0.05, 10, 17, 0.1, 8, 14],
    [3, 3.5, 1.7, 10, 17, 8],
    [17, 8, 0.05, 10, 0.1, 14],
]
HARTMANN_P = [
    [1312, 1696, 5569, 124, 8283, 5886],
    [2329, 4135, 8307, 3736, 1004, 9991],
    [2348, 1451, 3522, 2883, 3047, 6650],
    [4047, 8828, 8732, 5743, 1091, 381],
]
HARTMANN_ALPHA = [1.0, 1.2, 3.0, 3.2]


def branin(t):
    x1 = t.suggest_float("x1", -5.0, 10.0)
    x2 = t.suggest_float("x2", 0.0, 15.0)
    b = 5.1 / (4 * math.pi**2)
    c = 5 / math.pi
    s = 1 / (8 * math.pi)
    return (x2 - b * x1 * x1 + c * x1 - 6) ** 2 + 10 * (1 - s) * math.cos(x1) + 10


def hartmann6(t):
    x = [t.suggest_float(f"x{i}", 0.0, 1.0) for i in range(6)]
    out = 0.0
    for i in range(4):
        e = sum(HARTMANN_A[i][j] * (x[j] - 1e-4 * HARTMANN_P[i][j]) ** 2 for j in range(6))
        out -= HARTMANN_ALPHA[i] * math.exp(-e)
    return out


WINDOW_COST = {20: 4e-3, 50: 0.0, 100: 2e-3}
HIDDEN_COST = {128: 6e-3, 256: 2e-3, 384: 0.0, 512: 1e-3}


def paper_space(t):
    """checkup's tuning space (window and hidden size categorical, kl weight, log lr) with a
    smooth objective whose narrow valley couples kl and lr (100 times steeper across than
    along); optimum 0 at window 50, hidden 384,
    kl 0.4, lr 1e-4."""
    w = t.suggest_categorical("window", [20, 50, 100])
    h = t.suggest_categorical("hidden", [128, 256, 384, 512])
    kl = t.suggest_float("kl_weight", 0.01, 1.0)
    lr = t.suggest_float("lr", 1e-5, 1e-3, log=True)
    u = math.log10(lr) + 4.0
    v = kl - 0.4
    return WINDOW_COST[w] + HIDDEN_COST[h] + 5e-2 * (u - 1.5 * v) ** 2 + 5e-4 * (u + v) ** 2


OBJECTIVES = {"branin": branin, "hartmann6": hartmann6, "paper_space": paper_space}
SAMPLERS = {
    "optuna_default": lambda s: optuna.samplers.TPESampler(seed=s),
    "optuna_univariate": lambda s: optuna.samplers.TPESampler(seed=s, multivariate=False),
    "random": lambda s: optuna.samplers.RandomSampler(seed=s),
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--json")
    a = ap.parse_args()
    res = {}
    for on, f in OBJECTIVES.items():
        for sn, mk in SAMPLERS.items():
            bests = []
            for seed in range(a.seeds):
                st = optuna.create_study(direction="minimize", sampler=mk(seed))
                st.optimize(f, n_trials=a.trials)
                bests.append(st.best_value)
            res.setdefault(on, {})[sn] = sum(bests) / len(bests)
            print(f"{on:12s} {sn:18s} mean best {res[on][sn]:.6g}", flush=True)
    print(f"# optuna {optuna.__version__}, {a.seeds} seeds x {a.trials} trials", file=sys.stderr)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"optuna": optuna.__version__, "seeds": a.seeds, "trials": a.trials, "mean_best": res}, fh, indent=1)


if __name__ == "__main__":
    main()
