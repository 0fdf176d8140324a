#!/usr/bin/env python3
"""render-f3.py DIR: the [F3] Kinetix table (markdown) from DIR/{demonstrator,data,eval}."""
import json
import os
import subprocess
import sys

d = sys.argv[1]
levels = ["car_launch", "cartpole_thrust", "catapult", "catcher_v3", "h17_unicycle",
          "hard_lunar_lander", "mjc_half_cheetah", "trampoline", "chain_lander", "grasp_easy"]


def load(path):
    try:
        return json.load(open(path))
    except (OSError, ValueError):
        return None  # not run yet, or still being written


def commit(path):
    return open(path).read().strip() if os.path.exists(path) else None


FIVE_FLOW_STEPS = "b85ebd9"  # since this commit the Kinetix config trains with 5 flow steps


def five_flow_steps(c):
    """True if the data commit `c` (maybe with "+dirty") has the 5 training flow steps."""
    rc = subprocess.run(["git", "merge-base", "--is-ancestor", FIVE_FLOW_STEPS, c.split("+")[0]],
                        capture_output=True).returncode
    return rc == 0


def flow_note():
    """Which levels' checkpoints drew flow times tau ~ U(0, 1) and which used 5 flow steps."""
    data = {l: load(f"{d}/data/{l}.json") for l in levels}
    five = [l for l, t in data.items()
            if t and five_flow_steps(t.get("pretrain_commit", t["commit"]))]
    if not five:
        return ("these checkpoints drew flow times tau ~ U(0, 1): the Kinetix config has set the "
                f"paper's 5 training flow steps only since commit {FIVE_FLOW_STEPS}")
    if len(five) == len(levels):
        return (f"every checkpoint was made with the paper's 5 training flow steps (the Kinetix "
                f"config since commit {FIVE_FLOW_STEPS})")
    which = "the checkpoint of " + five[0] + " was" if len(five) == 1 else \
        "the checkpoints of " + ", ".join(five) + " were"
    return (f"{which} made with the paper's 5 training flow "
            f"steps (the Kinetix config since commit {FIVE_FLOW_STEPS}), the others drew flow "
            "times tau ~ U(0, 1)")


print("""## [F3] The 10 Kinetix levels on rapier2d <a id="f3"></a>

Success per level, 100 episodes per cell, action noise std 0.1 (the task's) in every cell.
Columns: the planner demonstrator at zero delay (`scripts/results-f3.sh demonstrator`, i.e.
`rtexpo rollout --task kinetix/L --policy demo --episodes 100 --seed 0 --json`); the pretrained
base policy (`scripts/results-f3.sh data`: `make demos pretrain TASK=kinetix/L`, 100 demos,
1500 BC steps of batch 64, prefix d ~ U{0..4}; """ + flow_note() + """) at d = 0 and at d = 4, C = 4 with the three
execution modes (`scripts/results-f3.sh eval`: `rtexpo eval --task kinetix/L --checkpoint
runs/kinetix/L/pretrained.ckpt --delay 0 --mode naive`, then `--delay 4 --mode
naive,rtc-guided,rtc-prefix`, 100 episodes, seeds 1000000..1000099). `render` rebuilds the
table from `runs/f3/`. A dash: not measured.
""")
cols = ["demonstrator d=0", "pretrained d=0", "naive d=4", "rtc-guided d=4", "rtc-prefix d=4"]
rows, sums, counts, commits = [], [0.0] * 5, [0] * 5, set()
for l in levels:
    cells = [None] * 5
    demo = load(f"{d}/demonstrator/{l}.json")
    if demo:
        cells[0] = (demo["successes"], demo["episodes"])
        commits.add(commit(f"{d}/demonstrator/{l}.commit"))
    ev = f"{d}/eval/{l}.jsonl"
    if os.path.exists(ev):
        commits.add(commit(f"{d}/eval/{l}.commit"))
        for line in open(ev):
            c = json.loads(line)
            key = {(0, "naive"): 1, (4, "naive"): 2, (4, "rtc-guided"): 3, (4, "rtc-prefix"): 4}.get(
                (c["delay"], c["mode"]))
            if key is not None:
                cells[key] = (c["successes"], c["episodes"])
    text = []
    for i, c in enumerate(cells):
        if c is None:
            text.append("–")
        else:
            text.append(f"{100 * c[0] / c[1]:.0f}%")
            sums[i] += 100 * c[0] / c[1]
            counts[i] += 1
    rows.append(f"| {l} | " + " | ".join(text) + " |")
avg = [f"**{s / n:.1f}%** ({n} levels)" if n else "–" for s, n in zip(sums, counts)]
print("| level | " + " | ".join(cols) + " |")
print("|---|" + "---|" * len(cols))
print("\n".join(rows))
print("| average | " + " | ".join(avg) + " |")
print("| paper average | – | 90.7% (BC d=0) | 55.2% (BC d=4) | – | 80.0% (RTC d=4) |")
print()
print(f"Commits (demonstrator and evaluation runs): {', '.join(sorted(c for c in commits if c))}. 100 episodes per cell; demonstrator "
      "episode seeds 0..99, policy evaluation seeds 1000000..1000099; action noise std 0.1 "
      "(the task's) in every cell.")
times = [load(f"{d}/data/{l}.json") for l in levels]
times = [t for t in times if t]
data_commits = sorted({c for t in times for c in (t["commit"], t.get("pretrain_commit")) if c})
if times:
    demos = sum(t["demos_s"] for t in times)
    pre = sum(t["pretrain_s"] for t in times)
    print()
    print(f"Data for {len(times)} level(s): demos {demos / 60:.1f} min in total "
          "(" + ", ".join(f"{t['level']} {t['demos_s']} s" for t in times) + "); "
          f"pretraining {pre / 60:.1f} min in total; made at commit(s) {', '.join(data_commits)} "
          "(demos and pretraining share the machine with the evaluation of the previous level).")
