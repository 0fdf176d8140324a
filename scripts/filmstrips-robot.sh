#!/usr/bin/env bash
# Regenerates the robot tasks' filmstrips, docs/robot-tasks/<task>.png: one episode of the
# scripted demonstrator at the default seed (1000000), 8 frames spread over it, each frame a top
# and a side view of the task's scene (`rtexpo render`); then the ROBOT-FILMSTRIPS section of
# docs/RESULTS.md that shows them, naming the command and the commit.
# Usage: scripts/filmstrips-robot.sh [TASKS...]   (default: the four robot tasks)
set -euo pipefail
cd "$(dirname "$0")/.."
RESULTS=docs/RESULTS.md
OUT=docs/robot-tasks
BIN=target/release/rtexpo
TASKS=${*:-ball_balance soccer_kick object_passing dynamic_picking}
commit=$(git rev-parse --short HEAD)
dirty=$(git status --porcelain --untracked-files=no -- . ':(exclude)docs' | grep -q . && echo "+dirty" || true)

if [ ! -x "$BIN" ]; then
  # The machine's shared CPU lock where there is one.
  if [ -e /work/cpu.lock ]; then flock /work/cpu.lock make build; else make build; fi
fi

mkdir -p "$OUT"
for task in $TASKS; do
  "$BIN" render --task "$task" --frames 8 --out "$OUT/$task.png"
done

# What each strip shows.
declare -A WHAT=(
  [ball_balance]="the plate (grey, the robot) and the ball (orange)."
  [soccer_kick]="the paddle (grey), the ball (white), the keeper (red) and the goal (white posts and line) on the table."
  [object_passing]="the gripper (grey palm and fingers), the block (orange) and the holder (blue hand and forearm)."
  [dynamic_picking]="the gripper (grey), the block (orange) and the rotating plate (black) on the table."
)
section=$(mktemp)
trap 'rm -f "$section"' EXIT
{
  echo "### Filmstrips of the robot tasks"
  echo
  echo "One episode of each task's scripted demonstrator (seed 1000000), 8 frames spread over it:"
  echo "every frame is the task's scene (what Foxglove's 3D panel draws) from the top (x right, y"
  echo "up) and from the side (x right, z up), at one scale fitted to the whole episode. Made by"
  echo "\`scripts/filmstrips-robot.sh\` at commit \`$commit$dirty\`, per task T:"
  echo
  echo "    target/release/rtexpo render --task T --frames 8 --out docs/robot-tasks/T.png"
  echo
  for task in ball_balance soccer_kick object_passing dynamic_picking; do
    [ -f "$OUT/$task.png" ] || continue
    echo "- $task: ${WHAT[$task]}"
    echo
    echo "  ![$task](robot-tasks/$task.png)"
  done
} > "$section"
# The section's place: right after the F11-TASKS tables.
if ! grep -q '^<!-- ROBOT-FILMSTRIPS:BEGIN -->$' "$RESULTS"; then
  sed -i 's/^<!-- F11-TASKS:END -->$/&\n\n<!-- ROBOT-FILMSTRIPS:BEGIN -->\n<!-- ROBOT-FILMSTRIPS:END -->/' "$RESULTS"
fi
python3 scripts/replace-section.py "$RESULTS" ROBOT-FILMSTRIPS "$section"
echo "$RESULTS: ROBOT-FILMSTRIPS at $commit$dirty"
