#!/usr/bin/env python3
"""render-f9.py DIR SECTION: the F9-PROBE or F9-BASE table (markdown) from DIR/{probe,base}."""
import glob
import json
import os
import re
import sys

d, section = sys.argv[1], sys.argv[2]
levels = ["car_launch", "cartpole_thrust", "catapult", "catcher_v3", "h17_unicycle",
          "hard_lunar_lander", "mjc_half_cheetah", "trampoline", "chain_lander", "grasp_easy"]


def read(path):
    try:
        return open(path).read()
    except OSError:
        return None


def cells(path):
    """The JSON lines of an `rtexpo eval --json` file, by mode."""
    text = read(path)
    if not text:
        return {}
    return {c["mode"]: c for c in map(json.loads, filter(None, text.splitlines()))}


def wilson(k, n, z=1.96):
    """Wilson 95% interval of k successes in n episodes, in percent."""
    if n == 0:
        return 0.0, 100.0
    p = k / n
    mid = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * ((p * (1 - p) / n + z * z / (4 * n * n)) ** 0.5) / (1 + z * z / n)
    return 100 * max(0.0, mid - half), 100 * min(1.0, mid + half)


def pct(k, n):
    lo, hi = wilson(k, n)
    digits = 1 if n >= 500 else 0
    return f"{100 * k / n:.{digits}f}% ({k}/{n}) [{lo:.{digits}f}-{hi:.{digits}f}]"


def average(cells_of_levels):
    """The mean over levels of (successes, episodes) cells, and the Wilson interval of all
    their episodes pooled."""
    v = cells_of_levels
    if not v:
        return "–"
    mean = 100 * sum(k / n for k, n in v) / len(v)
    lo, hi = wilson(sum(k for k, _ in v), sum(n for _, n in v))
    return f"**{mean:.1f}%** ({len(v)} levels) [{lo:.1f}-{hi:.1f}]"


def policy_cells(b, d0_column):
    """(column, eval cell) of a base policy's folder: d = 0 naive, then d = 4 in every mode."""
    d4 = cells(f"{b}/eval-final-d4.jsonl")
    return [(d0_column, cells(f"{b}/eval-final-d0.jsonl").get("naive"))] + \
        [(f"{mode} d=4", d4.get(mode)) for mode in ["naive", "rtc-guided", "rtc-prefix"]]


def add_cells(row, sums, pairs):
    """Appends each cell's success to `row` and (successes, episodes) to `sums[column]`."""
    for column, c in pairs:
        row.append(pct(c["successes"], c["episodes"]) if c else "–")
        if c:
            sums.setdefault(column, []).append((c["successes"], c["episodes"]))


def probe():
    print("### How much of the planner's action is chance\n")
    print("How much the planner's action depends on chance rather than on the state "
          "(`scripts/results-f9.sh probe`: `cargo run --release -p rtexpo-tasks --example "
          "labeller_probe -- LEVEL N`, N = `F9_PROBE_EPISODES`, the second number of the success "
          "column). At every replan of N planner episodes (seeds 0..N-1), two "
          "copies of the planner with other random streams are asked about the same state; the "
          "mean absolute difference of their first actions and of their first 8 actions (the "
          "chunk), as a fraction of each active dimension's range. Warm: the copies keep the plan "
          "the planner warm-starts from (the labeller of a DAgger round); cold: they forget it. Two "
          "independent uniform random actions differ by 0.333.\n")
    print("| level | planner success | states | warm: first action | warm: chunk | cold: first action | cold: chunk | commit |")
    print("|---|---|---|---|---|---|---|---|")
    for l in levels:
        text = read(f"{d}/probe/{l}.txt")
        if not text:
            print(f"| {l} | – | – | – | – | – | – | – |")
            continue
        m = re.search(r"planner success (\d+)/(\d+); (\d+) states; .*?warm ([\d.]+) / ([\d.]+), "
                      r"cold ([\d.]+) / ([\d.]+)", text)
        k, n, states, w1, w8, c1, c8 = m.groups()
        c = (read(f"{d}/probe/{l}.commit") or "?").strip()
        print(f"| {l} | {k}/{n} | {states} | {w1} | {w8} | {c1} | {c8} | {c} |")


def base(kind="base"):
    if kind == "dagger":
        print("### With DAgger rounds\n")
        if not glob.glob(f"{d}/dagger/*/run.json"):
            print("Not run at this commit: `F9_ROUNDS=2 F9_PROPOSE=1 scripts/results-f9.sh dagger "
                  "LEVEL...` makes this table.")
            return
        print("The same levels with DAgger rounds (`F9_ROUNDS=2 scripts/results-f9.sh dagger "
              "LEVEL`): the first policy and the demos are the table above's; each round's policy "
              "at d = 0 (50 episodes), the last one's in the final columns.\n")
        return table(kind)
    print("### Base policies on the 10 levels\n")
    print("Kinetix base policies from the planner's demonstrations and DAgger rounds "
          "(`scripts/results-f9.sh base LEVEL`): 100 planner episodes (seeds 0..99; the expert "
          "column is their success), BC on them (not delay-conditioned, flow times tau ~ U(0, 1), "
          "the steps of `deploy/config/kinetix.toml`), then per round 100 episodes in which the "
          "last policy acts (half of its chunks replaced by the planner's, DAgger's mixing) while "
          "the planner, planning alongside, labels every visited state, and BC from the last policy "
          "on all data. Rounds: d = 0, 50 episodes each (seeds 1000000..). Final: the last round's "
          "policy, 100 episodes a cell, d = 4 with C = 4. Success with Wilson 95% intervals in the "
          "JSON files under runs/f9/base/.\n")
    table(kind)


def table(kind):
    rounds = 0
    for l in levels:
        run = read(f"{d}/{kind}/{l}/run.json")
        rounds = max(rounds, json.loads(run)["rounds"] if run else 0)
    head = ["level", "expert d=0"] + [f"BC round {r} d=0" for r in range(rounds)] + \
        ["final d=0", "naive d=4", "rtc-guided d=4", "rtc-prefix d=4", "commit"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    sums = {}  # column -> (successes, episodes) of the levels that have it
    for l in levels:
        b = f"{d}/{kind}/{l}"
        if not os.path.isdir(b):
            continue
        row = [l]
        log = read(f"{b}/demos.log") or ""
        m = re.search(r"demonstrator success (\d+)/(\d+)", log)
        row.append(pct(int(m[1]), int(m[2])) if m else "–")
        for r in range(rounds):
            c = cells(f"{b}/eval-bc{r}.jsonl").get("naive")
            row.append(pct(c["successes"], c["episodes"]) if c else "–")
        add_cells(row, sums, policy_cells(b, "final d=0"))
        run = read(f"{b}/run.json")
        row.append(json.loads(run)["commit"] if run else "not finished")
        print("| " + " | ".join(row) + " |")
    if sums:
        n = len(sums.get("rtc-prefix d=4", []))
        avg = ["average (the levels with every cell)" if n else "average", "–"] + ["–"] * rounds
        for column in ["final d=0", "naive d=4", "rtc-guided d=4", "rtc-prefix d=4"]:
            avg.append(average(sums.get(column, [])))
        print("| " + " | ".join(avg + [""]) + " |")
    paper = ["paper (average of 10 levels)", "–"] + ["–"] * rounds + \
        ["90.7% (BC d=0)", "55.2% (BC d=4)", "80.0% (RTC d=4)", "–", ""]
    print("| " + " | ".join(paper) + " |")


# The paper's table of full simulation results: BC at d = 0, BC at d = 4, RTC at d = 4.
PAPER = {"car_launch": (94, 51, 70), "cartpole_thrust": (100, 37, 92), "catapult": (62, 31, 42),
         "catcher_v3": (97, 23, 90), "h17_unicycle": (97, 58, 74),
         "hard_lunar_lander": (95, 57, 87), "mjc_half_cheetah": (88, 72, 75),
         "trampoline": (84, 68, 85), "chain_lander": (95, 94, 94), "grasp_easy": (95, 61, 91)}


def expert():
    print("### Base policies cloned from PPO experts\n")
    print("Per level (`scripts/results-f9.sh expert LEVEL`): a PPO expert (`rtexpo expert`, the "
          "`[expert]` settings of `deploy/config/kinetix.toml`; a share of its training episodes "
          "start part-way along the planner's successful demonstrations, moved back toward the "
          "initial state as it learns to finish from them; it stops after two evaluations in a "
          "row at 95% or more); samples of its Gaussian as the demonstrator of 1000 episodes, as "
          "the benchmark records its experts, with the standard deviation of the label std column "
          "(before the squash; the benchmark's `action_sample_std`; own: the expert's, about 1 "
          "after a few million steps) (seeds 0..999; the expert column is their success); BC on them as in the table above (not "
          "delay-conditioned, tau ~ U(0, 1), the config's steps); 100 episodes a cell, d = 4 with "
          "C = 4, evaluation seeds 1000000..1000099, one PPO seed (0) a level; [lo-hi]: Wilson 95% "
          "intervals (averages: the mean over levels, the interval of all their episodes "
          "pooled). The planner column is the 100 planner episodes of the table above. The expert "
          "sees only the policy observation; asked twice about one state, its two labels differ "
          "only by its Gaussian's spread around one smooth mean, which a flow policy can learn, "
          "where the planner's differ by which plan its search happened to find (two samples "
          "differ: `expert_probe EXPERT 10`, the mean absolute difference of two samples at every "
          "state of 10 episodes as a fraction of the range; the planner's in F9-PROBE).\n")
    head = ["level", "planner d=0", "PPO env steps", "label std", "expert d=0", "two samples differ",
            "BC steps", "BC d=0", "naive d=4",
            "rtc-guided d=4", "rtc-prefix d=4", "paper BC d=0 / BC d=4 / RTC d=4", "commit"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    sums = {}
    for l in levels:
        b = f"{d}/expert/{l}"
        if not os.path.exists(f"{b}/expert.json"):
            continue
        row = [l]
        m = re.search(r"demonstrator success (\d+)/(\d+)", read(f"{d}/base/{l}/demos.log") or "")
        row.append(pct(int(m[1]), int(m[2])) if m else "–")
        e = json.loads(read(f"{b}/expert.json"))
        row.append(f"{e['env_steps'] / 1e6:.2f}M")
        row.append((read(f"{b}/demos.std") or "own").strip())
        m = re.search(r"demonstrator success (\d+)/(\d+)", read(f"{b}/demos.log") or "")
        row.append(pct(int(m[1]), int(m[2])) if m else "–")
        if m:
            sums.setdefault("expert d=0", []).append((int(m[1]), int(m[2])))
        m = re.search(r"differ by ([\d.]+)", read(f"{b}/probe.txt") or "")
        row.append(m[1] if m else "–")
        run = read(f"{b}/run.json")
        steps = json.loads(run)["steps"] if run else "–"
        row.append("config (2000)" if steps == "config" else str(steps))
        add_cells(row, sums, policy_cells(b, "BC d=0"))
        row.append(" / ".join(f"{v}%" for v in PAPER[l]))
        run = read(f"{b}/run.json")
        row.append(json.loads(run)["commit"] if run else "not finished")
        print("| " + " | ".join(row) + " |")
    avg = ["average", "–", "–", "–"]
    for column in ["expert d=0", "–", "–", "BC d=0", "naive d=4", "rtc-guided d=4", "rtc-prefix d=4"]:
        avg.append(average(sums.get(column, [])))
    print("| " + " | ".join(avg + ["", ""]) + " |")
    print("| paper (average of 10 levels) | – | – | – | – | – | – | 90.7% (BC d=0) | 55.2% (BC d=4) | "
          "80.0% (RTC d=4) | – | | |")
    variants()


def variants():
    """Every made base policy of a level (the current one and those kept in sample-STD/ and
    bc-STEPS/ folders, nested), by label std and pretraining steps."""
    print("\n#### Label std and pretraining budget\n")
    print("Every base policy the stage made per level: the current one and those it kept when "
          "its PPO budget, label std or pretraining steps changed (`ppo-STEPS/`, `sample-STD/`, "
          "`bc-STEPS/` under runs/f9/expert/LEVEL/; deploy/config/kinetix-experts.toml); 100 "
          "episodes a cell.\n")
    print("| level | PPO env steps | label std | BC steps | expert d=0 (its demos) | BC d=0 | naive d=4 | rtc-guided d=4 | rtc-prefix d=4 |")
    print("|---|---|---|---|---|---|---|---|---|")
    for l in levels:
        base = f"{d}/expert/{l}"
        found = []
        for root, dirs, files in os.walk(base):
            if "eval-final-d0.jsonl" in files:
                found.append(root)
        for p in sorted(found):
            # The label std: the nearest demos.std at or above p, else the folder's name.
            std, q = None, p
            while std is None and q.startswith(base):
                std = read(f"{q}/demos.std")
                if std is None and os.path.basename(q).startswith("sample-"):
                    std = os.path.basename(q)[len("sample-"):]
                q = os.path.dirname(q)
            run = read(f"{p}/run.json")
            steps = json.loads(run)["steps"] if run else "?"
            steps = "config (2000)" if steps == "config" else steps
            m, q = None, p
            while m is None and q.startswith(base):
                m = re.search(r"demonstrator success (\d+)/(\d+)", read(f"{q}/demos.log") or "")
                q = os.path.dirname(q)
            e, q = None, p
            while e is None and q.startswith(base):
                e = read(f"{q}/expert.json")
                q = os.path.dirname(q)
            ppo = f"{json.loads(e)['env_steps'] / 1e6:.2f}M" if e else "–"
            row = [l, ppo, (std or "own").strip(), str(steps), pct(int(m[1]), int(m[2])) if m else "–"]
            add_cells(row, {}, policy_cells(p, "BC d=0"))
            print("| " + " | ".join(row) + " |")


def delay():
    print("### What delay costs a perfect clone of the expert\n")
    print("`scripts/results-f9.sh delay-probe LEVEL` (`delay_probe EXPERT 100 0 4`, commit beside each "
          "row): the expert's mean acting on states 4 control steps old, 100 episodes (seeds "
          "1000000..) in three ways. *Feedback*: every step, the action it takes at the state "
          "4 steps old. *Chunks*: every 4 steps, its own noise-free continuation from the state "
          "4 steps old (the level restored to it, the expert rolled 8 steps ahead), actions 4..8 "
          "executed: what naive execution of a perfect clone reaches at d = 4, C = 4. *Inpainted "
          "chunks*: the same, the continuation first replaying the 4 in-flight actions: what a "
          "perfect real-time-chunking clone reaches. Beside them the base policies at d = 4 "
          "(F9-EXPERT) and the paper's BC and RTC at d = 4.\n")
    head = ["level", "expert d=0 (chunks, C = 4)", "feedback d=4", "chunks d=4", "inpainted chunks d=4",
            "BC naive d=4", "BC rtc-guided d=4", "BC rtc-prefix d=4", "paper BC d=4 / RTC d=4", "commit"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    sums = {}
    pattern = r"observations (\d+) steps old: feedback (\d+)/(\d+), chunks \(C = 4\) (\d+)/\d+, inpainted chunks (\d+)/\d+"
    # The levels' experts, then any other expert probed (runs/f9/expert-try/LEVEL-NAME/), not
    # in the averages.
    tried = sorted(glob.glob(f"{d}/expert-try/*/delay-probe.txt"))
    rows = [(l, f"{d}/expert/{l}", sums) for l in levels] + [("average", None, None)] + \
        [(f"{p.split('/')[-2]} (expert-try)", os.path.dirname(p), {}) for p in tried]
    for l, b, into in rows:
        if b is None:
            avg = ["average"] + [average(sums.get(c, [])) for c in
                                 ["expert d=0", "feedback", "chunks", "inpainted", "naive", "rtc-guided",
                                  "rtc-prefix"]]
            print("| " + " | ".join(avg + ["", ""]) + " |")
            continue
        text = read(f"{b}/delay-probe.txt")
        if not text:
            continue
        by_k = {int(m[1]): m for m in re.finditer(pattern, text)}
        if 0 not in by_k or 4 not in by_k:
            continue
        n = int(by_k[0][3])
        row = [l]
        cols = [("expert d=0", int(by_k[0][4])), ("feedback", int(by_k[4][2])),
                ("chunks", int(by_k[4][4])), ("inpainted", int(by_k[4][5]))]
        for name, k in cols:
            row.append(pct(k, n))
            into.setdefault(name, []).append((k, n))
        d4 = cells(f"{b}/eval-final-d4.jsonl")
        add_cells(row, into, [(mode, d4.get(mode)) for mode in ["naive", "rtc-guided", "rtc-prefix"]])
        level = l.split(" ")[0].split("-")[0]
        row.append(f"{PAPER[level][1]}% / {PAPER[level][2]}%")
        row.append((read(f"{b}/delay-probe.commit") or "–").strip())
        print("| " + " | ".join(row) + " |")
    inpaint()


def inpaint():
    print("\n#### How closely the chunks follow the actions in flight\n")
    print("`scripts/results-f9.sh inpaint-probe LEVEL` (`inpaint_probe kinetix/LEVEL bc.ckpt 50 4 4`): "
          "the level's base policy at d = 4, C = 4, 50 episodes per mode (seeds 1000000..); per chunk "
          "boundary, the mean absolute difference (raw action units, over the action's "
          "dimensions) between the new chunk's first 4 positions and the 4 actions in flight, "
          "the jump from the last in-flight action to the first executed one, and the mean step "
          "between consecutive actions inside chunks.\n")
    print("| level | mode | success | chunk vs in-flight | jump at the switch | step inside chunks | commit |")
    print("|---|---|---|---|---|---|---|")
    pattern = (r"d=4 C=4 (\S+): (\d+)/(\d+) at the goal; chunk vs in-flight ([\d.]+), "
               r"jump at the switch ([\d.]+), step inside chunks ([\d.]+)")
    for l in levels:
        b = f"{d}/expert/{l}"
        text = read(f"{b}/inpaint-probe.txt")
        if not text:
            continue
        commit = (read(f"{b}/inpaint-probe.commit") or "–").strip()
        for m in re.finditer(pattern, text):
            print(f"| {l} | {m[1]} | {pct(int(m[2]), int(m[3]))} | {m[4]} | {m[5]} | {m[6]} | {commit} |")


def ppo_runs():
    print("### PPO runs: with and without the curriculum\n")
    print("Every `rtexpo expert` run under runs/f9/ (`progress.jsonl`, one line per update of 4096 "
          "steps; its command in `command.txt`, or the F9-EXPERT stage's): training episodes "
          "that start as the task does and reach the goal, summed over the run; the last "
          "deterministic evaluation (32 episodes, seeds 1000000..); how far before a recorded "
          "episode's end the curriculum's starts reached.\n")
    print("| run | env steps | training successes from the initial state / episodes | last evaluation | curriculum back | command |")
    print("|---|---|---|---|---|---|")
    dirs = [(f"expert/{l}", f"{d}/expert/{l}") for l in levels] + \
        [(f"expert-try/{n}", p) for n, p in sorted(
            (os.path.basename(p), p) for p in glob.glob(f"{d}/expert-try/*") if os.path.isdir(p))]
    for name, p in dirs:
        text = read(f"{p}/progress.jsonl")
        if not text:
            continue
        rows = [json.loads(x) for x in text.splitlines() if x.strip()]
        ok = sum(r["successes"] for r in rows)
        eps = sum(r["episodes"] for r in rows)
        evals = [r for r in rows if "eval_successes" in r]
        last = f"{evals[-1]['eval_successes']}/{evals[-1]['eval_episodes']}" if evals else "–"
        back = rows[-1].get("curriculum_back")
        cmd = (read(f"{p}/command.txt") or "scripts/results-f9.sh expert").strip()
        print(f"| {name} | {rows[-1]['env_steps'] / 1e6:.2f}M | {ok}/{eps} | {last} | "
              f"{back if back is not None else 'none'} | {cmd} |")


{"F9-PROBE": probe, "F9-BASE": base, "F9-DAGGER": lambda: base("dagger"),
 "F9-EXPERT": expert, "F9-DELAY": delay, "F9-PPO": ppo_runs}[section]()
