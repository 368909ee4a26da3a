#!/usr/bin/env bash
# The GPU variant of the README's mobilenet recipe, in at most 10 minutes of wall time on one CUDA
# GPU with 16 CPU cores: render SynthNOCS, train, write OUT/model.pt, evaluate it on a small test split.
#
# Usage:
#     tools/train_gpu.sh OUT
#
#     OUT/data       the rendered SynthNOCS splits (train, neg, test; a rerun skips the complete images)
#     OUT/model.pt   the trained model file (CPU tensors: it loads on a machine without a GPU)
#     OUT/train.jsonl, OUT/checkpoint.pt   the run's log and checkpoint (lightproto train --out OUT)
#
# Every knob below can be set from the environment (e.g. ITERATIONS=2000 tools/train_gpu.sh OUT).
#
# The recipe is the README's CPU run of the default model (MediaPipe's "oidv4" trunk with its last 8
# entries fine-tuned from the first iteration at a quarter of the decoder's learning rate, cells-hard
# targets, foreground BCE, one one-cycle schedule, 30 % object-free samples), with these changes for
# the GPU:
#   * --device cuda --amp: the backend's forward pass under bfloat16 autocast, losses in float32.
#   * batch 32 instead of 8, lr 4e-3 instead of 2e-3: 32 images keep the GPU busy while 12 data
#     workers can still feed it (annotating costs about 36 CPU-ms per image, so 12 workers supply
#     about 10 batches of 32 per second), and AdamW's peak lr is scaled by sqrt(32 / 8) = 2, the
#     usual rule for adaptive optimisers (linear scaling to 8e-3 is too hot for a one-cycle peak).
#     The warm-up stays 10 % of the run and eta_min lr / 1000, as in the README.
#   * --workers 12: 12 of the 16 cores annotate batches; the main process and CUDA use the rest.
#
# Wall-time budget (600 s in all), from per-image render costs measured on a shared 2-core machine
# with one worker (`nice -n 19 lightproto synth /tmp/gpu_probe --split train --images 40 --size
# 384x288 --workers 1`, process start-up included): plain scenes 6.4 CPU-s / 40 = 0.16 CPU-s per
# image; with --photos 19.4 / 40 = 0.49; --negatives 6.3 / 40 = 0.16. On 16 workers at an assumed
# 85 % parallel efficiency (13.6 cores), and a CPU second there taken as one here:
#   render train  4000 images with photos   4000 x 0.49 / 13.6  ~ 145 s
#   render neg    1700 object-free samples  1700 x 0.16 / 13.6  ~  20 s
#   render test    100 plain scenes          100 x 0.16 / 13.6  ~   1 s   (+ ~5 s start-up per split)
#   train         the rest of the budget less EVAL_RESERVE_S    ~ 320 s
#   check + evaluate on the CPU (100 images, 16 threads)        ~  60 s   (EVAL_RESERVE_S = 90, which
#                                                 also covers the training run's start-up and model file)
# The iteration count (ITERATIONS = 1500, i.e. 4.5 iterations per second) is a GUESS: no GPU was
# available where this script was written, and a CPU step time says nothing about a GPU's. Check it on
# the first GPU run: the script prints the measured iterations per second; set ITERATIONS to about
# that times the training seconds it prints. Whatever ITERATIONS is, training stops at the deadline
# (lightproto train --max-minutes): a stopped run still writes its model, but its one-cycle schedule,
# planned for ITERATIONS, has not annealed, so the printed table then understates the recipe. Training
# the trunk's last 8 entries makes each step dearer than a frozen trunk's (on the CPU 7 % dearer: 1.57
# against 1.47 s per batch of 8, README "Real photos"): another reason to check the rate.
set -euo pipefail

if [[ $# -ne 1 || $1 == -* ]]; then
    echo "usage: $0 OUT" >&2
    exit 2
fi
OUT=$1

BUDGET_S=${BUDGET_S:-600}            # wall-clock seconds for the whole script
EVAL_RESERVE_S=${EVAL_RESERVE_S:-90} # seconds kept for the CPU check and the evaluation
RENDER_WORKERS=${RENDER_WORKERS:-16}
N_TRAIN=${N_TRAIN:-4000}
N_NEG=${N_NEG:-1700}
N_TEST=${N_TEST:-100}
SIZE=${SIZE:-384x288}
ITERATIONS=${ITERATIONS:-1500}
BATCH=${BATCH:-32}
LR=${LR:-4e-3}
WORKERS=${WORKERS:-12}
T2=${T2:-0.5} # similarity threshold for the evaluation: what `lightproto calibrate` chose for the README's CPU run
PHOTO_DIRS=(/usr/share/wallpapers /usr/share/backgrounds)

DATA=$OUT/data

stage() { # print a stage's name with the seconds spent so far
    printf '[%4ds] %s\n' "$SECONDS" "$*"
}

python - <<'EOF'
import torch
if not torch.cuda.is_available():
    raise SystemExit("error: torch.cuda.is_available() is False: this script needs a CUDA GPU "
                     "(the CPU recipe is in docs/training.md)")
print(f"GPU: {torch.cuda.get_device_name(0)}, torch {torch.__version__}, CUDA {torch.version.cuda}")
EOF
if (($(nproc) < RENDER_WORKERS)); then
    echo "warning: $(nproc) cores for $RENDER_WORKERS render workers: the 10-minute budget assumes 16" >&2
fi
mkdir -p "$OUT"

# Real-photo backgrounds and object-free negatives from the Debian wallpaper packages (README,
# docs/photo_sources.md), when they are installed.
photos=()
for dir in "${PHOTO_DIRS[@]}"; do
    if [[ -d $dir ]] && [[ -n $(find "$dir" -type f \( -iname '*.jpg' -o -iname '*.jpeg' -o -iname '*.png' \) -print -quit) ]]; then
        photos+=("$dir")
    fi
done
train_data=("$DATA::train")
weights=()
stage "render $N_TRAIN training images ($SIZE, $RENDER_WORKERS workers)"
if ((${#photos[@]})); then
    echo "real photos from: ${photos[*]}"
    lightproto synth "$DATA" --split train --images "$N_TRAIN" --seed 1 --size "$SIZE" --workers "$RENDER_WORKERS" \
        --photos "${photos[@]}" --no-progress
    stage "render $N_NEG object-free negatives"
    lightproto synth "$DATA" --split neg --images "$N_NEG" --seed 1 --size "$SIZE" --workers "$RENDER_WORKERS" \
        --negatives "${photos[@]}" --no-progress
    train_data+=("$DATA::neg")
    weights=(--weights 0.7 0.3) # the CPU recipe's share of object-free samples
else
    echo "no wallpaper photos in ${PHOTO_DIRS[*]}: plain procedural backgrounds and no object-free negatives" \
        "(apt-get install plasma-workspace-wallpapers mate-backgrounds lomiri-wallpapers gnome-backgrounds" \
        "ukui-wallpapers for the full recipe)"
    lightproto synth "$DATA" --split train --images "$N_TRAIN" --seed 1 --size "$SIZE" --workers "$RENDER_WORKERS" \
        --no-progress
fi
stage "render $N_TEST test images"
lightproto synth "$DATA" --split test --images "$N_TEST" --seed 1 --size "$SIZE" --workers "$RENDER_WORKERS" \
    --no-progress

train_s=$((BUDGET_S - SECONDS - EVAL_RESERVE_S))
if ((train_s < 60)); then
    echo "error: only ${train_s} s left for training of the ${BUDGET_S} s budget; lower N_TRAIN" >&2
    exit 1
fi
max_minutes=$(awk -v s="$train_s" 'BEGIN { printf "%.2f", s / 60 }')
warmup=$((ITERATIONS / 10))
eta_min=$(awk -v lr="$LR" 'BEGIN { printf "%g", lr / 1000 }')
stage "train $ITERATIONS iterations of batch $BATCH on cuda (at most $max_minutes min)"
rm -f "$OUT/train.jsonl" "$OUT/checkpoint.pt" # a new run, not a resume
lightproto train --data "${train_data[@]}" "${weights[@]}" --out "$OUT" \
    --backend mobilenet --backend-config '{"preset": "oidv4", "fpn_dim": 96, "head_dim": 64, "finetune_blocks": 8}' \
    --iterations "$ITERATIONS" --batch-size "$BATCH" --lr "$LR" --pretrained-lr-scale 0.25 --eta-min "$eta_min" \
    --warmup "$warmup" --schedule one-cycle --targets cells-hard --max-cells 256 --fg-bce-weight 1.0 \
    --device cuda --amp --threads 4 --workers "$WORKERS" --log-every 50 --checkpoint-every 500 \
    --max-minutes "$max_minutes"

# What the run measured, to set ITERATIONS for the next run (see the budget above).
python - "$OUT/train.jsonl" "$ITERATIONS" <<'EOF'
import json, sys
lines = [json.loads(x) for x in open(sys.argv[1], encoding="utf-8")]
last = [x for x in lines if "wall_s" in x][-1]
rate = last["iteration"] / last["wall_s"]
stopped = any(x.get("stopped") for x in lines)
print(f"trained {last['iteration']} of {sys.argv[2]} iterations in {last['wall_s']:.0f} s: {rate:.2f} it/s, "
      f"final loss {last['loss']:.3f}" + (" (stopped at the deadline: schedule not annealed)" if stopped else ""))
EOF

stage "check that the model file loads without a GPU"
CUDA_VISIBLE_DEVICES="" python - "$OUT/model.pt" <<'EOF'
import sys
import torch
blob = torch.load(sys.argv[1], weights_only=True)  # no map_location: a CUDA tensor would fail to load here
tensors = [v for v in blob["state_dict"].values() if isinstance(v, torch.Tensor)]
assert tensors and all(t.device.type == "cpu" for t in tensors), "model file holds non-CPU tensors"
print(f"{sys.argv[1]}: {len(tensors)} CPU tensors, loads with CUDA hidden")
EOF

stage "evaluate on $N_TEST test images (CPU, t2 $T2)"
CUDA_VISIBLE_DEVICES="" lightproto evaluate --data "$DATA" --split test --model "$OUT/model.pt" --limit "$N_TEST" \
    --threads "$(nproc)" --set similarity_threshold="$T2" --set instance_similarity_threshold="$T2"
stage "done: $OUT/model.pt"
