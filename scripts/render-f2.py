#!/usr/bin/env python3
"""render-f2.py DIR: the [F2] learning table from DIR/seed*/summary.json (written by
`rtexpo train`), as markdown on stdout. Nothing here is typed in: every number is read from the
summaries, with the commit each run was made on (DIR/seed*/commit)."""
import glob
import json
import math
import os
import sys


def wilson(k, n, z=1.959964):
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


root = sys.argv[1]
runs = []
for path in sorted(glob.glob(os.path.join(root, "seed*", "summary.json"))):
    s = json.load(open(path))
    cpath = os.path.join(os.path.dirname(path), "commit")
    s["commit"] = open(cpath).read().strip() if os.path.exists(cpath) else "?"
    # The learner's own last line has the final update-call count.
    lpath = os.path.join(os.path.dirname(path), "learner.stderr")
    if os.path.exists(lpath):
        for line in open(lpath):
            if "stopping after" in line:
                s["update_calls"] = int(line.split("stopping after")[1].split()[0])
    runs.append(s)
print("### Online RT-EXPO-FT, ball balancing, chunk-delay d = 5, C = 8, H = 16")
print()
print("`scripts/results-f2.sh learn 0 1 2`, i.e. per seed `rtexpo train --checkpoint "
      "runs/ball_balance/pretrained.ckpt --demos runs/ball_balance/demos.mcap --seed S --json`. "
      "Evaluation episodes use seeds 1000000.. (the same for the pretrained policy and every "
      "evaluation); the pretrained row is the checkpoint alone with rtc-prefix, no fine-tuning.")
print()
print("| seed | commit | env steps | training episodes (successes) | update calls | wall time | "
      "pretrained (rtc-prefix) | evaluations during training | final RT-EXPO-FT |")
print("|---|---|---:|---:|---:|---:|---:|---|---:|")
tot = {"bk": 0, "bn": 0, "fk": 0, "fn": 0}
for s in runs:
    b = s.get("baseline") or {}
    evals = s.get("evals", [])
    fin = evals[-1] if evals else None
    mids = ", ".join(f"{e['successes']}/{e['episodes']} @ {e['env_steps']}" for e in evals[:-1])
    if b:
        tot["bk"] += b["successes"]; tot["bn"] += b["episodes"]
    if fin:
        tot["fk"] += fin["successes"]; tot["fn"] += fin["episodes"]
    print(f"| {s['seed']} | `{s['commit']}` | {s['env_steps']} | {s['training_episodes']} "
          f"({s['training_successes']}) | {s['update_calls']} | {s['seconds']/60:.0f} min | "
          + (f"{b['successes']}/{b['episodes']}" if b else "-") + f" | {mids or '-'} | "
          + (f"{fin['successes']}/{fin['episodes']}" if fin else "-") + " |")
if runs:
    lo, hi = wilson(tot["bk"], tot["bn"])
    flo, fhi = wilson(tot["fk"], tot["fn"])
    print()
    print(f"All seeds: pretrained {tot['bk']}/{tot['bn']} = {100*tot['bk']/max(1,tot['bn']):.0f}% "
          f"[{100*lo:.0f}%, {100*hi:.0f}%]; RT-EXPO-FT after training {tot['fk']}/{tot['fn']} = "
          f"{100*tot['fk']/max(1,tot['fn']):.0f}% [{100*flo:.0f}%, {100*fhi:.0f}%] (Wilson 95%). "
          f"{len(runs)} seed(s).")
