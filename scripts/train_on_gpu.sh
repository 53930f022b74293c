#!/usr/bin/env bash
# Train the UR keypoint model where a GPU and many cores are at hand, keeping only what has to come back.
#
#   scripts/train_on_gpu.sh OUT_DIR            # or with OUT set in the environment
#   TINY=1 scripts/train_on_gpu.sh /tmp/gpu    # the same steps at toy size: try it on the CPU first
#
# 1. simulate-corpus with every core (the shipped model's training corpus: UR3/UR5/UR10, the seen camera models);
# 2. train on it (--device auto: the GPU where torch sees one, else the CPU), a checkpoint every epoch;
# 3. copy checkpoint.pt, config.json and log.csv into OUT_DIR (written under a temporary name, renamed when
#    complete), refusing a checkpoint over MAX_MIB. Nothing else is kept: the corpus stays on that machine.
# To continue a run on a fresh machine, bring its three files along and set RESUME to their folder.
#
# Settings (environment): ENCODER (lite0), EPOCHS (30), BATCH (16), PLACEMENTS (600), FRAMES (10),
# MAX_SIDE (512), SEED (0), WORKERS (all cores), DEVICE (auto), WORK (scratch folder, /tmp/armsight_gpu),
# ARMSIGHT (the armsight command: .venv/bin/armsight where present, else armsight), MAX_MIB (60).
# Needs armsight installed (scripts/setup.sh, or pip install with a CUDA torch there). Nothing here needs a GPU.
set -euo pipefail

OUT_DIR=${1:-${OUT:-}}
[ -n "$OUT_DIR" ] || { echo "error: give the output folder (scripts/train_on_gpu.sh OUT_DIR)" >&2; exit 2; }
cd "$(dirname "$0")/.."
if [ -z "${ARMSIGHT:-}" ]; then
  if [ -x .venv/bin/armsight ]; then ARMSIGHT=.venv/bin/armsight; else ARMSIGHT=armsight; fi
fi
ENCODER=${ENCODER:-lite0} EPOCHS=${EPOCHS:-30} BATCH=${BATCH:-16} PLACEMENTS=${PLACEMENTS:-600}
FRAMES=${FRAMES:-10} MAX_SIDE=${MAX_SIDE:-512} SEED=${SEED:-0} WORKERS=${WORKERS:-$(nproc)}
DEVICE=${DEVICE:-auto} WORK=${WORK:-/tmp/armsight_gpu} MAX_MIB=${MAX_MIB:-60}
EXTRA=()
if [ "${TINY:-0}" = 1 ]; then
  PLACEMENTS=4 FRAMES=3 EPOCHS=1 BATCH=4 MAX_SIDE=160
  EXTRA=(--input-size 64x53)
  [ "$ENCODER" = small ] && EXTRA+=(--width 8)
fi

t0=$(date +%s)
mkdir -p "$WORK"
echo "corpus: $PLACEMENTS placements x $FRAMES frames, $WORKERS workers"
"$ARMSIGHT" simulate-corpus --family ur --placements "$PLACEMENTS" --frames "$FRAMES" --seed "$SEED" \
  --max-side "$MAX_SIDE" --workers "$WORKERS" --camera kinect_v2 --camera realsense_d435 \
  --camera azure_kinect --camera random --out "$WORK/corpus" --overwrite
t1=$(date +%s)

RUN="$WORK/run"
if [ -n "${RESUME:-}" ]; then
  mkdir -p "$RUN"
  cp "$RESUME/checkpoint.pt" "$RESUME/config.json" "$RUN/"
  [ -f "$RESUME/log.csv" ] && cp "$RESUME/log.csv" "$RUN/"
  MODE=(--resume)
else
  MODE=(--overwrite)
fi
echo "train: $ENCODER, $EPOCHS epochs, batch $BATCH, device $DEVICE"
"$ARMSIGHT" train "$WORK/corpus" --out "$RUN" "${MODE[@]}" --encoder "$ENCODER" --epochs "$EPOCHS" \
  --batch-size "$BATCH" --seed "$SEED" --val-split recording --device "$DEVICE" \
  --loader-workers "$(( WORKERS > 8 ? 8 : WORKERS ))" --no-tune "${EXTRA[@]}"
t2=$(date +%s)

size_mib=$(( $(stat -c %s "$RUN/checkpoint.pt") / 1048576 ))
if [ "$size_mib" -gt "$MAX_MIB" ]; then
  echo "error: $RUN/checkpoint.pt is $size_mib MiB, over MAX_MIB=$MAX_MIB" >&2
  exit 1
fi
mkdir -p "$OUT_DIR"
tmp="$OUT_DIR/.train_on_gpu.partial"
rm -rf "$tmp" && mkdir -p "$tmp"
cp "$RUN/checkpoint.pt" "$RUN/config.json" "$RUN/log.csv" "$tmp/"
for f in checkpoint.pt config.json log.csv; do mv -f "$tmp/$f" "$OUT_DIR/$f"; done
rmdir "$tmp"
echo "corpus $(( t1 - t0 )) s, training $(( t2 - t1 )) s; wrote $OUT_DIR/{checkpoint.pt,config.json,log.csv}" \
     "($size_mib MiB). Here: armsight train CORPUS --out RUN --resume with them in RUN, or armsight tune RUN DATASET."
