#!/usr/bin/env python3
"""render-f11.py DIR: the F11-TASKS tables (markdown) from DIR/{demonstrator,base}."""
import json
import os
import sys

d = sys.argv[1]
tasks = ["ball_balance", "soccer_kick", "object_passing", "dynamic_picking"]


def lines(path):
    try:
        return [json.loads(l) for l in open(path) if l.strip()]
    except (OSError, ValueError):
        return []


def commit(path):
    return open(path).read().strip() if os.path.exists(path) else "–"


def pct(c):
    lo, hi = c.get("success_ci95") or c.get("ci95")
    return f"{100 * c['success_rate']:.0f}% [{100 * lo:.0f}-{100 * hi:.0f}]"


print("### Scripted demonstrators at zero delay and at the task's delay\n")
print("The simulated robot tasks (`scripts/results-f11.sh demonstrator`: `rtexpo rollout --task T "
      "--policy demo --obs-delay D --episodes 100 --seed 0 --json`; seeds 0..99). The scripted "
      "demonstrator acting on the latest observation, and on observations as old as the task's "
      "deployment delay d (its config's `chunk.delay`; the paper's d). Success with Wilson 95% "
      "intervals.\n")
print("| task | demonstrator d=0 | demonstrator at the task's d | d | commit |")
print("|---|---|---|---|---|")
for t in tasks:
    cells = lines(f"{d}/demonstrator/{t}.jsonl")
    if len(cells) < 2:
        continue
    print(f"| {t} | {pct(cells[0])} | {pct(cells[1])} | {cells[1]['obs_delay']} | "
          f"{commit(f'{d}/demonstrator/{t}.commit')} |")

rows = []
for t in tasks:
    cells = lines(f"{d}/base/{t}/eval.jsonl")
    if not cells:
        continue
    by = {(c["mode"], c["delay"]): c for c in cells}
    delay = max(c["delay"] for c in cells)
    row = [t]
    for mode in ["naive", "rtc-guided", "rtc-prefix"]:
        for dl in [0, delay]:
            c = by.get((mode, dl))
            row.append(pct(c) if c else "–")
    row += [str(delay), commit(f"{d}/base/{t}/commit")]
    rows.append(row)
if rows:
    print("\n### Pretrained base policies under the chunk-delay condition\n")
    print("Pretrained base policies (`scripts/results-f11.sh base`: `rtexpo demos`, `rtexpo "
          "pretrain` with each task's config, then `rtexpo eval --delay 0,config --mode "
          "naive,rtc-guided,rtc-prefix --episodes 100`; seeds 1000000..1000099; C from the "
          "config).\n")
    print("| task | naive d=0 | naive at d | rtc-guided d=0 | rtc-guided at d | rtc-prefix d=0 | "
          "rtc-prefix at d | d | commit |")
    print("|---|---|---|---|---|---|---|---|---|")
    for row in rows:
        print("| " + " | ".join(row) + " |")
