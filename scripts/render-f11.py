#!/usr/bin/env python3
"""render-f11.py DIR SECTION: one F11 section (markdown) of docs/RESULTS.md:
tasks (DIR/demonstrator, DIR/base), learn (DIR/learn) or wallclock (DIR/wallclock, beside the
chunk-delay seed 0 of DIR/learn)."""
import json
import os
import re
import sys

d = sys.argv[1]
section = sys.argv[2] if len(sys.argv) > 2 else "tasks"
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


# The paper's real-world table (tab:real_world): SFT w/ RTC and Real-Time EXPO-FT, x/30.
PAPER = {"dynamic_picking": (22, 30), "ball_balance": (12, 28), "object_passing": (22, 30),
         "soccer_kick": (16, 28)}


def wilson(k, n):
    if n == 0:
        return (0.0, 1.0)
    z = 1.959964
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * (p * (1 - p) / n + z * z / (4 * n * n)) ** 0.5 / den
    return (max(0.0, mid - half), min(1.0, mid + half))


def frac(k, n):
    lo, hi = wilson(k, n)
    return f"{k}/{n} = {100 * k / max(n, 1):.0f}% [{100 * lo:.0f}-{100 * hi:.0f}]"


def summary(path):
    s = lines(path)
    return s[-1] if s else None


def final(s):
    f = s["final_eval"][0]
    return f["successes"], f["episodes"]


def baseline(s):
    b = s["baseline"]
    return f"{b['successes']}/{b['episodes']}"


def during(s):
    """The evaluations during training (the last one is the final)."""
    return ", ".join(f"{e['successes']}/{e['episodes']} @ {e['env_steps']}" for e in s["evals"][:-1])


def tasks_section():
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



def learn_section():
    runs = []
    for t in tasks:
        base = f"{d}/learn/{t}"
        if not os.path.isdir(base):
            continue
        for seed in sorted(os.listdir(base)):
            s = summary(f"{base}/{seed}") if seed.endswith(".json") else None
            if s:
                runs.append((t, seed[4:-5], s, commit(f"{base}/{seed[:-5]}.commit")))
    if not runs:
        return
    print("### Real-Time EXPO-FT on the robot tasks (chunk-delay)\n")
    print("`scripts/results-f11.sh learn`: per task and seed, `rtexpo train --task T --checkpoint "
          "runs/f11/base/T/pretrained.ckpt --demos runs/f11/base/T/demos.mcap --seed S --json` "
          "(the task's embedded config and env-step budget; chunk-delay at the config's d). "
          "Evaluation seeds 1000000.. for the pretrained policy (rtc-prefix) and every evaluation; "
          "Wilson 95% intervals. Wall times are those of runs that shared the machine with other "
          "work (the learner runs at SCHED_IDLE and gets only what is left): the quiet machine's "
          "time of the ball-balancing run is `make run`'s (F6-RUN).\n")
    print("| task | seed | env steps | update calls | wall time | pretrained (rtc-prefix) | "
          "evaluations during training | final Real-Time EXPO-FT | commit |")
    print("|---|---:|---:|---:|---:|---|---|---|---|")
    for t, seed, s, c in runs:
        print(f"| {t} | {seed} | {s['env_steps']} | {s['update_calls']} | "
              f"{s['seconds'] / 60:.0f} min | {baseline(s)} | {during(s)} | "
              f"{frac(*final(s))} | `{c}` |")
    print("\n| task | seeds | pretrained (rtc-prefix) | Real-Time EXPO-FT | paper: SFT w/ RTC | "
          "paper: Real-Time EXPO-FT |")
    print("|---|---:|---|---|---:|---:|")
    pooled = [0, 0, 0, 0]
    for t in tasks:
        rs = [s for (tt, _, s, _) in runs if tt == t]
        if not rs:
            continue
        bk = sum(s["baseline"]["successes"] for s in rs)
        bn = sum(s["baseline"]["episodes"] for s in rs)
        fk = sum(final(s)[0] for s in rs)
        fn = sum(final(s)[1] for s in rs)
        pooled = [pooled[0] + bk, pooled[1] + bn, pooled[2] + fk, pooled[3] + fn]
        p0, p1 = PAPER[t]
        print(f"| {t} | {len(rs)} | {frac(bk, bn)} | {frac(fk, fn)} | {p0}/30 | {p1}/30 |")
    print(f"| all run | | {frac(pooled[0], pooled[1])} | {frac(pooled[2], pooled[3])} | "
          "12.5/30 = 42% (avg of 4) | 29/30 = 97% (avg of 4) |")


def utd_of(run):
    """The UTD a run's learner logged when it seeded its replay (None if not found)."""
    try:
        m = re.search(r"replay seeded .*? utd=(\d+)", open(f"{run}/learner.stderr").read())
    except OSError:
        return None
    return int(m.group(1)) if m else None


def chunk_delay_reference(t, utd):
    """Seed 0 of the chunk-delay runs at the same UTD: the learn stage's, or the one kept
    from before the config's UTD changed (`learn-utd<N>/`)."""
    for run in (f"{d}/learn/{t}/seed0", f"{d}/learn-utd{utd}/{t}/seed0"):
        if utd is not None and utd_of(run) == utd:
            return summary(f"{run}.json")
    return None


def wallclock_section():
    rows = []
    for t in tasks:
        w = summary(f"{d}/wallclock/{t}.json")
        if not w:
            continue
        utd = utd_of(f"{d}/wallclock/{t}")
        c = chunk_delay_reference(t, utd)
        rows.append((t, w, c, commit(f"{d}/wallclock/{t}.commit"), utd))
    if not rows:
        return
    print("### Real-Time EXPO-FT on the wall clock, the learner beside the robot\n")
    print("`scripts/results-f11.sh wallclock`: `rtexpo train --task T --latency wall-clock "
          "--inject-latency-ms 100 --seed 0` on the base stage's checkpoint and demos: the actor "
          "on the 30 Hz monotonic clock (SCHED_FIFO), the inference server and the learner "
          "(SCHED_IDLE, its intake thread at normal priority) on the same cores, the learner "
          "keeping pace (`--keep-pace`: a call that starts behind runs 1/lag of its steps, "
          "counted). The chunk-delay column is seed 0 of the chunk-delay runs at the same config, "
          "budget and seed (the table above, or the run kept from before the config's UTD "
          "changed: `runs/f11/learn-utd<N>/`). The actor's counters are its own (`summary.json`); transitions "
          "built are the actor's own count of the records it published (chunk transitions and "
          "critic-only reward windows; resends not counted), stored the learner's.\n")
    print("| task | UTD | env steps | wall-clock success | chunk-delay success (seed 0) | ratio | "
          "missed deadlines | hold steps | transitions built / stored / resent | "
          "overwritten in stream | calls run / due | calls cut (critic steps cut) | "
          "learner stopped after the actor | commit |")
    print("|---|---:|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for t, w, c, cm, utd in rows:
        a = w["actor_summaries"][0]
        lr = w.get("learner") or {}
        k, n = final(w)
        ck, cn = final(c) if c else (None, None)
        ratio = f"{(k / n) / (ck / cn):.2f}" if c and ck else "–"
        after = (lr.get("stopped_ns", 0) - a.get("train_end_ns", 0)) * 1e-9
        print(f"| {t} | {utd if utd is not None else '–'} | {w['env_steps']} | {frac(k, n)} | "
              f"{frac(ck, cn) if c else 'not run'} | {ratio} | {a['missed_deadlines']} | "
              f"{a['hold_steps']} of {a['ticks']} ({100 * a['hold_steps'] / max(a['ticks'], 1):.2f}%) | "
              f"{a['transitions_published']} / {lr.get('transitions_stored', '–')} / "
              f"{a['transitions_resent']} | {lr.get('overwritten_in_stream', '–')} | "
              f"{lr.get('update_calls', '–')} / {lr.get('calls_due', '–')} | "
              f"{lr.get('calls_cut', '–')} ({lr.get('critic_steps_cut', '–')}) | {after:.1f} s | "
              f"`{cm}` |")


def probe_section():
    base = f"{d}/probe"
    names = sorted(n[:-5] for n in os.listdir(base) if n.endswith(".json")) if os.path.isdir(base) else []
    rows = [(n, summary(f"{base}/{n}.json")) for n in names]
    rows = [(n, s) for n, s in rows if s]
    if not rows:
        return
    print("### One value changed: what moves the learning result\n")
    print("`scripts/results-f11.sh probe TASK NAME KEY=VALUE...`: the run of `F11-LEARN` (seed 0) "
          "with the task's config changed in the values given (`--config runs/f11/probe/"
          "TASK-NAME.toml`); beside it, seed 0 of `F11-LEARN` as it is.\n")
    print("| task | changed | pretrained (rtc-prefix) | evaluations during training | final | "
          "as configured (F11-LEARN seed 0) | commit |")
    print("|---|---|---|---|---|---|---|")
    for n, s in rows:
        t = s["task"]
        what = open(f"{base}/{n}.what").read().strip() if os.path.exists(f"{base}/{n}.what") else n
        ref = summary(f"{d}/learn/{t}/seed0.json")
        print(f"| {t} | `{what}` | {baseline(s)} | {during(s)} | "
              f"{frac(*final(s))} | {frac(*final(ref)) if ref else '–'} | "
              f"`{commit(f'{base}/{n}.commit')}` |")


{"tasks": tasks_section, "learn": learn_section, "wallclock": wallclock_section,
 "probe": probe_section}[section]()
