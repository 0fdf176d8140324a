#!/usr/bin/env bash
# One host's part of a run spread over several hosts (see README.md, "Several hosts").
#
#   learner host:  deploy/multihost/launch.sh learner-host --actors N --listen tcp/0.0.0.0:7447 [rtexpo train args]
#   actor host:    deploy/multihost/launch.sh actor-host --first I --count M --actors N \
#                      --connect tcp/LEARNER:7447 [--servers K] [rtexpo-actor args]
#
# Every host is given the same --namespace (RTEXPO_NAMESPACE, default "lab") and the same
# --actors N (the run's total: every host sizes its services for it). The learner host runs
# `rtexpo train --remote-actors`, which starts the learner, the inference server(s) and this
# host's bridge, counts the actors' ActorDone and sends Shutdown when all N are done; an actor
# host starts its bridge and actors I..I+M-1, each with its share of the env-step budget, and
# waits: the actors exit when done, the bridge when the Shutdown arrives.
set -euo pipefail
BIN=${RTEXPO_BIN:-$(cd "$(dirname "$0")/../.." && pwd)/target/release}
NS=${RTEXPO_NAMESPACE:-lab}
role=${1:?learner-host or actor-host}
shift

case "$role" in
learner-host)
    listen=()
    rest=()
    while [ $# -gt 0 ]; do
        case "$1" in
        --listen) listen+=(--bridge-listen "$2"); shift 2 ;;
        *) rest+=("$1"); shift ;;
        esac
    done
    exec "$BIN/rtexpo" train --remote-actors --namespace "$NS" "${listen[@]}" "${rest[@]}"
    ;;
actor-host)
    first=0 count=1 actors=1 servers=1 steps="" out=${RTEXPO_OUT:-runs/actor-host}
    connect=() rest=()
    while [ $# -gt 0 ]; do
        case "$1" in
        --first) first=$2; shift 2 ;;
        --count) count=$2; shift 2 ;;
        --actors) actors=$2; shift 2 ;;
        --servers) servers=$2; shift 2 ;;
        --env-steps) steps=$2; shift 2 ;;   # the run's total, as given to rtexpo train
        --connect) connect+=(--connect "$2"); shift 2 ;;
        --out) out=$2; shift 2 ;;
        *) rest+=("$1"); shift ;;
        esac
    done
    max=$(( actors > 5 ? actors : 5 ))
    domain="rtexpo_${NS}_"
    meet=(--namespace "$NS" --ipc-domain "$domain" --max-actors "$max")
    mkdir -p "$out"
    "$BIN/rtexpo" remove-domain "$domain" >/dev/null 2>&1 || true
    "$BIN/rtexpo-bridge" "${meet[@]}" --role actor-host --servers "$servers" "${connect[@]}" \
        --summary "$out/bridge.json" 2>"$out/bridge.stderr" &
    bridge=$!
    pids=()
    for ((i = first; i < first + count; i++)); do
        budget=()
        if [ -n "$steps" ]; then budget=(--env-steps $(( (steps + actors - 1) / actors ))); fi
        "$BIN/rtexpo-actor" "${meet[@]}" --index "$i" --servers "$servers" "${budget[@]}" \
            --log "$out/actor$i.mcap" --summary "$out/actor$i-summary.json" "${rest[@]}" \
            2>"$out/actor$i.stderr" &
        pids+=($!)
    done
    status=0
    for p in "${pids[@]}"; do wait "$p" || status=1; done
    wait "$bridge" || status=1
    "$BIN/rtexpo" remove-domain "$domain" >/dev/null 2>&1 || true
    exit $status
    ;;
*)
    echo "usage: $0 learner-host|actor-host [args]" >&2
    exit 2
    ;;
esac
