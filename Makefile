# rtexpo: `make run` (the main job on the embedded default task) and `make test`.
# Everything builds with --release into the one shared target/ directory: burn and rapier are
# one to two orders of magnitude slower unoptimized, and tests train real networks.

CARGO   ?= cargo
TASK    ?= ball_balance
RUNS    ?= runs
EPISODES ?= 100
ACTORS  ?= 1
SEED    ?= 0
# `make eval`'s second delay: the deployment delay of the task's config (or a number).
DELAY   ?= config
BIN     := target/release/rtexpo
TASKDIR := $(RUNS)/$(TASK)
DEMOS   := $(TASKDIR)/demos.mcap
CKPT    := $(TASKDIR)/pretrained.ckpt

.PHONY: run build test lint demos pretrain eval inspect clean-runs bench-nets bench-system bench-learn bench-scale bench-torch fault-test

GRID    ?= quick
JOBS    ?= 2
METHOD  ?= rt-expo-ft
# A task configuration file for `make run`'s training instead of the embedded
# deploy/config/$(TASK).toml (empty: embedded). Demos and pretraining use the embedded one.
CONFIG  ?=
# The actors' timeline: chunk-delay (the paper's simulated delay) or wall-clock (the 30 Hz loop
# on the monotonic clock, with INJECT_MS of latency added to every chunk).
LATENCY ?= chunk-delay
INJECT_MS ?= 100

## run: demos -> pretrain (both reused once made) -> online RT-EXPO-FT with the learner, the
## inference server and $(ACTORS) actor(s) -> evaluation table. Ctrl-C stops all cleanly.
run: $(CKPT)
	$(BIN) train --task $(TASK) --checkpoint $(CKPT) --demos $(DEMOS) --actors $(ACTORS) \
		--seed $(SEED) --method $(METHOD) $(if $(CONFIG),--config $(CONFIG)) \
		--latency $(LATENCY) $(if $(filter wall-clock,$(LATENCY)),--inject-latency-ms $(INJECT_MS)) \
		--out $(TASKDIR)/train-seed$(SEED)$(if $(filter wall-clock,$(LATENCY)),-wallclock)

## eval: the pretrained policy alone, every execution mode, d = 0 and the task's delay
## (C from the task's config)
eval: $(CKPT)
	$(BIN) eval --task $(TASK) --checkpoint $(CKPT) --delay 0,$(DELAY) \
		--mode naive,rtc-guided,rtc-prefix --episodes $(EPISODES)

## inspect: `rtexpo inspect summary` of the latest run's logs (the newest folder under $(RUNS)
## holding MCAP files; LOGDIR=... picks another)
LOGDIR ?= $(shell ls -td $$(find $(RUNS) -name '*.mcap' -printf '%h\n' 2>/dev/null | sort -u) 2>/dev/null | head -1)
inspect: build
	@test -n "$(LOGDIR)" || { echo "no MCAP logs under $(RUNS)/ yet: make run first"; exit 1; }
	$(BIN) inspect summary $(wildcard $(LOGDIR)/*.mcap $(LOGDIR)/*.mcap.part)

build:
	$(CARGO) build --release --workspace

demos: $(DEMOS)
pretrain: $(CKPT)

# Order-only on `build`: rebuilding the binaries does not remake the data.
$(DEMOS): | build
	@mkdir -p $(TASKDIR)
	$(BIN) demos --task $(TASK) --out $@

$(CKPT): $(DEMOS) | build
	$(BIN) pretrain --task $(TASK) --demos $(DEMOS) --out $@

## test: everything a clean clone must pass (tests, then formatting and clippy)
test: build
	$(CARGO) test --release --workspace
	$(MAKE) lint

lint:
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --release --workspace --all-targets -- -D warnings

## bench-nets: the network operations beside PyTorch (bench-torch, run first) and this machine's
## single-thread SGEMM rate, one table
bench-nets: build bench-torch
	$(BIN) bench nets

## bench-scale: rtexpo bench scale (training runs with 1..16 actors, the paper-size and a small
## base policy, chunk-delay and wall-clock; table + results/scale/scale.json)
bench-scale: $(CKPT)
	$(BIN) bench scale --data $(TASKDIR) --latency chunk-delay,wall-clock

## fault-test: the fault-injection latency tests (rtexpo fault): every scenario on a short
## supervised training run of $(TASK); table, and runs/$(TASK)/fault/fault.json
FAULT_STEPS ?= 600
fault-test: $(CKPT)
	$(BIN) fault --task $(TASK) --checkpoint $(CKPT) --demos $(DEMOS) --env-steps $(FAULT_STEPS) \
		--out $(TASKDIR)/fault

bench-system: $(CKPT)
	$(BIN) bench system --checkpoint $(CKPT)

## bench-torch: the operations of `rtexpo bench nets` in PyTorch (CPU, eager, one thread) ->
## target/bench-torch.json; the venv (target/torchenv, about 4 GiB) is made once
bench-torch:
	bash scripts/torchenv.sh >/dev/null
	target/torchenv/bin/python scripts/bench-torch.py --out target/bench-torch.json

## bench-learn: the grid deploy/grids/$(GRID).toml (tasks x methods x seeds), $(JOBS) runs at a
## time; results/$(GRID)/{table.md,curves.png,final.png,runs/*.json}. Finished runs are kept.
bench-learn: build
	$(BIN) bench learn --grid deploy/grids/$(GRID).toml --jobs $(JOBS)

clean-runs:
	rm -rf $(RUNS)
