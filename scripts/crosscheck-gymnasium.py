#!/usr/bin/env python3
"""Cross-check offbpg's tasks against Gymnasium's own environments.

Runs the same fixed controllers over the same number of random starts in Gymnasium
(`Reacher-v5`, `InvertedPendulum-v5`, from `pip install "gymnasium[mujoco]"`) and in offbpg
(`offbpg evaluate`), and checks that the mean returns agree within their Monte Carlo error
(|difference| <= Z * combined standard error). Start states are drawn independently on each side
(the two simulators use different random streams), so only the means can be compared.

Setup (once): pip install "gymnasium[mujoco]" numpy, and cargo build --release.

Usage: scripts/crosscheck-gymnasium.py [--offbpg PATH] [--episodes N] [--z Z] [--json OUT]
Exit status 0 when every controller agrees, 1 otherwise. With 1000 starts per side it takes a
few minutes (the pendulum's 1000-step episodes in Python dominate). A documented check, not CI.

The controllers are linear in offbpg's default features (reacher: the joint servo with
nearest-solution IK, recomputed here from Gymnasium's observation; pendulum: observation plus
bias), and actions are clipped to the control range as both environments do.
"""
import argparse
import json
import math
import subprocess
import sys

import numpy as np

L1, L2 = 0.1, 0.11  # reacher link length and fingertip offset (metres)


def wrap(x):
    return (x + math.pi) % (2 * math.pi) - math.pi


def reacher_servo_features(o):
    """phi = (q0* - q0, q1* - q1, dq0/10, dq1/10, 1), with q* the two-link IK solution nearest to
    the current joint angles (q0 difference wrapped)."""
    q0, q1 = math.atan2(o[2], o[0]), math.atan2(o[3], o[1])
    tx, ty = o[4], o[5]
    c = min(1.0, max(-1.0, (tx * tx + ty * ty - L1 * L1 - L2 * L2) / (2 * L1 * L2)))
    best = None
    for q1s in (math.acos(c), -math.acos(c)):
        q0s = math.atan2(ty, tx) - math.atan2(L2 * math.sin(q1s), L1 + L2 * math.cos(q1s))
        e0, e1 = wrap(q0s - q0), q1s - q1
        d = e0 * e0 + e1 * e1
        if best is None or d < best[0]:
            best = (d, e0, e1)
    return np.array([best[1], best[2], o[6] * 0.1, o[7] * 0.1, 1.0])


def pendulum_features(o):
    return np.array([o[0], o[1], o[2], o[3], 1.0])


TASKS = {
    "reacher": dict(gym_id="Reacher-v5", features=reacher_servo_features, low=-1.0, high=1.0,
                    controllers={
                        "zero": [[0, 0, 0, 0, 0], [0, 0, 0, 0, 0]],
                        "reference-servo": [[0.25, 0, -0.5, 0, 0], [0, 0.2, 0, -0.4, 0]],
                        "soft-servo": [[0.1, 0, -0.2, 0, 0], [0, 0.08, 0, -0.2, 0]],
                    }),
    "pendulum": dict(gym_id="InvertedPendulum-v5", features=pendulum_features, low=-3.0, high=3.0,
                     controllers={
                         "zero": [[0, 0, 0, 0, 0]],
                         "weak-pd": [[0, 1.0, 0, 0.1, 0]],
                         "medium-pd": [[0, 2.0, 0, 0.2, 0]],
                         "reference": [[0.1, 3.0, 0.1, 0.3, 0]],
                     }),
}


def gym_returns(task, weights, episodes):
    import gymnasium as gym
    spec = TASKS[task]
    env = gym.make(spec["gym_id"])
    W = np.array(weights, dtype=float)
    out = []
    for s in range(episodes):
        o, _ = env.reset(seed=s)
        total, done = 0.0, False
        while not done:
            a = np.clip(W @ spec["features"](o), spec["low"], spec["high"])
            o, r, term, trunc, _ = env.step(a)
            total += r
            done = term or trunc
        out.append(total)
    r = np.array(out)
    return dict(mean=float(r.mean()), stderr=float(r.std(ddof=1) / math.sqrt(len(r))), episodes=len(r))


def offbpg_returns(offbpg, task, weights, episodes):
    w = ";".join(",".join(repr(float(x)) for x in row) for row in weights)
    cmd = [offbpg, "evaluate", "--env", task, "--weights", w, "--episodes", str(episodes), "--json"]
    res = subprocess.run(cmd, check=True, capture_output=True, text=True)
    d = json.loads(res.stdout)
    return dict(mean=d["mean"], stderr=d["stderr"], episodes=d["episodes"])


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--offbpg", default="target/release/offbpg", help="offbpg binary")
    ap.add_argument("--episodes", type=int, default=1000, help="starts per controller and side")
    ap.add_argument("--z", type=float, default=3.0, help="allowed |difference| in combined standard errors")
    ap.add_argument("--tasks", default="reacher,pendulum")
    ap.add_argument("--json", help="write the rows to this file")
    args = ap.parse_args()
    rows, ok = [], True
    print(f"{'task':9} {'controller':16} {'gymnasium':>18} {'offbpg':>18} {'diff/se':>8}")
    for task in args.tasks.split(","):
        for name, weights in TASKS[task]["controllers"].items():
            g = gym_returns(task, weights, args.episodes)
            o = offbpg_returns(args.offbpg, task, weights, args.episodes)
            se = math.hypot(g["stderr"], o["stderr"])
            z = (o["mean"] - g["mean"]) / se if se > 0 else (0.0 if o["mean"] == g["mean"] else math.inf)
            agree = abs(z) <= args.z
            ok &= agree
            rows.append(dict(task=task, controller=name, gymnasium=g, offbpg=o, z=z, agree=agree))
            print(f"{task:9} {name:16} {g['mean']:9.3f} ± {g['stderr']:6.3f} {o['mean']:9.3f} ± {o['stderr']:6.3f} {z:8.2f}"
                  + ("" if agree else "  DISAGREE"))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
