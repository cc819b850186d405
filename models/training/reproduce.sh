#!/usr/bin/env bash
# Redoes the bundled graphs end to end: data, training, export, evaluation (Table II).
# Stages 1-2 make the classic graphs (out/classic/, served until 2026-12-21), stages 3-5 the
# street graphs from them; the last step writes the bundled graphs into models/. Many hours of
# training on a 2-core CPU (each run's time is on its card: models/README.md,
# docs/model-history.md).
#   models/training/reproduce.sh                 the bundled graphs (CPU)
#   models/training/reproduce.sh --paper-size    the paper's network, for GPUs (below)
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo build --release --locked
BIN=target/release/fisheyedet
[ -x .venv-train/bin/python ] || { python3 -m venv .venv-train && .venv-train/bin/pip install -q -r models/training/requirements.txt; }
if [ "${1:-}" = "--paper-size" ]; then
  # The paper's network (ResNet18, decoder at 0.3125 of YOLOv3's, 544x288, 13.3 M parameters),
  # polygon24 and box, for a GPU: data as the bundled graphs' plus the street world, bf16 (or
  # fp16) autocast, channels-last, one process per GPU under torchrun (LAUNCH, default all the
  # GPUs of this machine). Measured here on 2 CPU cores: ~3.9 s per 8-frame step, so about
  # 100 h for this recipe; not run here. The 53 MB graphs are over the 15 MB limit: they are
  # written to out/paper/, not models/.
  LAUNCH=${LAUNCH:-"$PWD/.venv-train/bin/torchrun --nproc_per_node=gpu"}
  S="--width 1280 --height 966"
  [ -f out/paper-classic/annotations.json ] || $BIN synth --out out/paper-classic --scenes 2500 --seed 1 $S
  [ -f out/paper-street/annotations.json ] || $BIN synth --out out/paper-street --scenes 2500 --seed 101 --style sunny,overcast,random $S
  [ -f out/paper-neg/annotations.json ] || $BIN synth --out out/paper-neg --scenes 500 --seed 105 --style sunny,overcast,random --scenario distractors $S
  [ -f out/street-val/annotations.json ] || $BIN synth --out out/street-val --scenes 60 --seed 102 --style sunny,overcast,random --width 640 --height 483
  [ -f out/synth-test/annotations.json ] || $BIN synth --out out/synth-test --scenes 100 --seed 4242
  (cd models/training && $LAUNCH train.py --data ../../out/paper-classic,../../out/paper-street,../../out/paper-neg \
      --val ../../out/street-val --out ../../out/paper --reps box,polygon24 --width 1.0 --head-width 0.3125 \
      --input 544x288 --epochs 40 --batch 64 --lr 2e-3 --augment --device auto --amp auto --checkpoint-every 500)
  .venv-train/bin/python models/training/export.py --checkpoint out/paper/best.pt --out out/paper --frames out/synth-test/images
  for m in box polygon24; do
    $BIN eval detections --data out/synth-test --model out/paper/$m.onnx --json > out/paper/table2-$m.json
  done
  python3 models/training/table2.py out/paper/table2-{box,polygon24}.json
  exit 0
fi
[ -f out/synth-train/annotations.json ] || $BIN synth --out out/synth-train --scenes 750 --seed 1
[ -f out/synth-val/annotations.json ] || $BIN synth --out out/synth-val --scenes 100 --seed 9001
[ -f out/synth-test/annotations.json ] || $BIN synth --out out/synth-test --scenes 100 --seed 4242
(cd models/training && ../../.venv-train/bin/python train.py --data ../../out/synth-train --val ../../out/synth-val \
    --out ../../out/train --width 0.3125 --input 272x144 --epochs 28 --batch 16)
.venv-train/bin/python models/training/export.py --checkpoint out/train/best.pt --out out/classic --frames out/synth-test/images
# Stage 2, polygon24 only (models/README.md): fine-tuned from the stage-1 graph on twice the data
# (seed 2 added), the checkpoint picked on a third set (seed 7). 2a: L_poly weighted up, its
# downward rays most, 7 epochs of a 15-epoch plan; 2b: from 2a's pick, plus L_vertex, 8 epochs.
[ -f out/synth-train2/annotations.json ] || $BIN synth --out out/synth-train2 --scenes 750 --seed 2
[ -f out/synth-val7/annotations.json ] || $BIN synth --out out/synth-val7 --scenes 100 --seed 7
TRAIN=../../out/synth-train,../../out/synth-train2
(cd models/training && ../../.venv-train/bin/python train.py --data $TRAIN --val ../../out/synth-val7 \
    --out ../../out/train-ft --reps polygon24 --init-onnx ../../out/classic/polygon24.onnx --init-bn frozen --width 0.3125 --input 272x144 \
    --epochs 15 --max-steps 2625 --batch 16 --lr 5e-4 --warmup 0.1 --poly-weight 10 --lower-rays 2 --seed 2027)
.venv-train/bin/python models/training/export.py --checkpoint out/train-ft/best.pt --out out/train-ft --frames out/synth-test/images
(cd models/training && ../../.venv-train/bin/python train.py --data $TRAIN --val ../../out/synth-val7 \
    --out ../../out/train-ft-b --reps polygon24 --init-onnx ../../out/train-ft/polygon24.onnx --init-bn frozen --width 0.3125 --input 272x144 \
    --epochs 8 --batch 16 --lr 3e-4 --warmup 0.1 --poly-weight 10 --lower-rays 2 --vertex-weight 1 --seed 2028)
.venv-train/bin/python models/training/export.py --checkpoint out/train-ft-b/best.pt --out out/classic --frames out/synth-test/images
# Stage 3, polygon24 on the street world (issue 23, models/README.md): fine-tuned from stage 2 on
# the street styles sunny, overcast and random (dusk held out), distractor-only streets and the
# classic set, with photometric and sensor augmentation; picked on street seed 102. Written to
# out/train-street/; models/README.md says where it went.
S="--width 640 --height 483"
[ -f out/street-train/annotations.json ] || $BIN synth --out out/street-train --scenes 1000 --seed 101 --style sunny,overcast,random $S
[ -f out/classic-train/annotations.json ] || $BIN synth --out out/classic-train --scenes 750 --seed 1 $S
[ -f out/street-neg/annotations.json ] || $BIN synth --out out/street-neg --scenes 150 --seed 105 --style sunny,overcast,random --scenario distractors $S
[ -f out/street-val/annotations.json ] || $BIN synth --out out/street-val --scenes 60 --seed 102 --style sunny,overcast,random $S
(cd models/training && ../../.venv-train/bin/python train.py --data ../../out/street-train,../../out/classic-train,../../out/street-neg \
    --val ../../out/street-val --out ../../out/train-street --reps polygon24 --init-onnx ../../out/classic/polygon24.onnx --init-bn frozen --width 0.3125 \
    --input 272x144 --epochs 9 --batch 16 --lr 5e-4 --warmup 0.1 --poly-weight 10 --lower-rays 2 --vertex-weight 1 \
    --seed 2031 --augment)
.venv-train/bin/python models/training/export.py --checkpoint out/train-street/best.pt --out out/train-street --frames out/synth-test/images
# Stage 3b, the committed street graph models/street/polygon24-street-int8.onnx (2026-12-20):
# as stage 3 but with the BatchNorms recalibrated (--init-bn recalibrate, the default), the
# distractor-only streets twice, 13 epochs at 1.5e-3 (a); then (a)'s export, the distractor
# streets four times, 3 epochs at 3e-4 (b); then int8 with 32 classic + 32 street frames.
NEG=../../out/street-neg
STREET=../../out/street-train,../../out/classic-train
(cd models/training && ../../.venv-train/bin/python train.py --data $STREET,$NEG,$NEG \
    --val ../../out/street-val --out ../../out/train-s13 --reps polygon24 --init-onnx ../../out/classic/polygon24.onnx --input 272x144 \
    --epochs 13 --batch 16 --lr 1.5e-3 --warmup 0.1 --poly-weight 10 --lower-rays 2 --vertex-weight 1 --seed 2070 --augment)
.venv-train/bin/python models/training/export.py --checkpoint out/train-s13/best.pt --out out/train-s13 --frames out/synth-test/images
(cd models/training && ../../.venv-train/bin/python train.py --data $STREET,$NEG,$NEG,$NEG,$NEG \
    --val ../../out/street-val --out ../../out/train-s13b --reps polygon24 --init-onnx ../../out/train-s13/polygon24.onnx \
    --input 272x144 --epochs 3 --batch 16 --lr 3e-4 --warmup 0.1 --poly-weight 10 --lower-rays 2 --vertex-weight 1 \
    --seed 2071 --augment)
.venv-train/bin/python models/training/export.py --checkpoint out/train-s13b/best.pt --out out/train-s13b --frames out/synth-test/images
[ -f out/calib-classic/annotations.json ] || $BIN synth --out out/calib-classic --scenes 8 --seed 777
[ -f out/calib-street/annotations.json ] || $BIN synth --out out/calib-street --scenes 8 --seed 778 --style sunny,overcast,random
mkdir -p out/calib-mix/images && cp out/calib-classic/images/*.jpg out/calib-mix/images/
for f in out/calib-street/images/*.jpg; do cp "$f" "out/calib-mix/images/street_$(basename "$f")"; done
.venv/bin/python models/training/quantize.py --calib out/calib-mix --frames 64 --out out/q13 out/train-s13b/polygon24.onnx
# Stage 3c, the committed street graph since 2026-12-21: (b)'s export fine-tuned at 352x256
# (nearer the cameras' 4:3 than 272x144; the anchors stretched per axis), the distractor streets
# of seeds 105 and 106 (8800 frames), 5 epochs at 1e-3 (planned as 6, re-planned to 5 in epoch 2
# by SIGTERM and a resume with --epochs 5); then int8 as in 3b.
[ -f out/street-neg2/annotations.json ] || $BIN synth --out out/street-neg2 --scenes 300 --seed 106 --style sunny,overcast,random --scenario distractors $S
(cd models/training && ../../.venv-train/bin/python train.py --data $STREET,$NEG,../../out/street-neg2 \
    --val ../../out/street-val --out ../../out/train-352 --reps polygon24 --init-onnx ../../out/train-s13b/polygon24.onnx \
    --input 352x256 --epochs 5 --batch 16 --lr 1e-3 --warmup 0.1 --poly-weight 10 --lower-rays 2 --vertex-weight 1 \
    --seed 2090 --augment --checkpoint-every 100)
.venv-train/bin/python models/training/export.py --checkpoint out/train-352/best.pt --out out/train-352 --frames out/synth-test/images
.venv/bin/python models/training/quantize.py --calib out/calib-mix --frames 64 --out out/train-352/q out/train-352/polygon24.onnx
# Stage 3d, the committed street graph since 2026-12-21 (afternoon): 3c's export fine-tuned on
# mined hard negatives: 500 new distractor-only scenes, the frames 3c fires on at score >= 0.3
# (594 of 2000) listed twice beside the full mix, 2 epochs at 4e-4; then int8 as before.
[ -f out/street-neg3/annotations.json ] || $BIN synth --out out/street-neg3 --scenes 500 --seed 107 --style sunny,overcast,random --scenario distractors $S
$BIN eval detections --data out/street-neg3 --model out/train-352/q/polygon24-int8.onnx --save-predictions out/neg3-preds.json --json > /dev/null
.venv-train/bin/python models/training/mine_negatives.py --data out/street-neg3 --predictions out/neg3-preds.json --score 0.3 --out out/hardneg3
HARD=../../out/street-neg2,../../out/street-neg3,../../out/hardneg3,../../out/hardneg3
(cd models/training && ../../.venv-train/bin/python train.py --data $STREET,$NEG,$HARD \
    --val ../../out/street-val --out ../../out/train-hn --reps polygon24 --init-onnx ../../out/train-352/polygon24.onnx \
    --input 352x256 --epochs 2 --batch 16 --lr 4e-4 --warmup 0.1 --poly-weight 10 --lower-rays 2 --vertex-weight 1 \
    --seed 2110 --augment --checkpoint-every 100)
.venv-train/bin/python models/training/export.py --checkpoint out/train-hn/best.pt --out out/train-hn --frames out/synth-test/images
.venv/bin/python models/training/quantize.py --calib out/calib-mix --frames 64 --out out/train-hn/q out/train-hn/polygon24.onnx
# The held-out sets: classic seed 4242 (above), the training styles on seed 4243, the dusk family,
# and streets with nothing to detect.
[ -f out/street-test/annotations.json ] || $BIN synth --out out/street-test --scenes 60 --seed 4243 --style sunny,overcast,random
[ -f out/dusk-test/annotations.json ] || $BIN synth --out out/dusk-test --scenes 60 --seed 4244 --style dusk
[ -f out/distractors-test/annotations.json ] || $BIN synth --out out/distractors-test --scenes 60 --seed 4245 --style sunny,overcast,dusk --scenario distractors
# Stage 4, Table II in the street world (docs/training.md; the oriented box and the ellipse are
# bundled since 2026-12-21, the box graph of this stage is not): the
# box graph from its classic graph, 8 epochs at 352x256 on the four sets of stage 3c; the oriented
# box and the ellipse from the street polygon graph (its int8 form dequantised), 2 epochs each;
# each exported fp32 and scored on the held-out sets beside the committed street polygon graph.
(cd models/training && ../../.venv-train/bin/python train.py --init-onnx ../../out/classic/box.onnx --reps box --input 352x256 \
    --data $STREET,$NEG,../../out/street-neg2 --val ../../out/street-val --out ../../out/train-box-352 \
    --epochs 8 --batch 16 --lr 1.5e-3 --warmup 0.1 --augment --seed 2100 --checkpoint-every 100)
.venv-train/bin/python models/training/dequantize.py out/train-hn/q/polygon24-int8.onnx out/p24s.onnx
for r in oriented_box ellipse; do
  (cd models/training && ../../.venv-train/bin/python train.py --init-onnx ../../out/p24s.onnx --reps $r --input 352x256 \
      --data $STREET,$NEG,../../out/street-neg2 --val ../../out/street-val --out ../../out/train-$r-352 \
      --epochs 2 --batch 16 --lr 1e-3 --warmup 0.1 --augment --seed 2132 --checkpoint-every 100)
done
for r in box oriented_box ellipse; do
  .venv-train/bin/python models/training/export.py --checkpoint out/train-$r-352/best.pt --out out/train-$r-352 --frames out/synth-test/images
done
for s in street-test dusk-test synth-test distractors-test; do
  for m in out/train-{box,oriented_box,ellipse}-352/*.onnx out/train-hn/q/polygon24-int8.onnx; do
    $BIN eval detections --data out/$s --model $m --json > "out/table2-$s-$(basename $m .onnx).json"
  done
  python3 models/training/table2.py out/table2-$s-{box,oriented_box,ellipse,polygon24-int8}.json
done
# Stage 5 (2026-12-21, evening; models/README.md): 600 more street scenes (seed 108), the frames
# the stage-3d graph fires on among stage 3d's 2000 distractor frames, and --zoom (a window of
# a frame around one of its pedestrians, scaled up: zoom.py). The box graph from the street
# polygon graph (2 epochs), and the polygon graph from itself (planned as 3 epochs, re-planned
# to 2 at step 565 of the first by SIGTERM and a resume with --epochs 2; run here as 2).
[ -f out/street-train2/annotations.json ] || $BIN synth --out out/street-train2 --scenes 600 --seed 108 --style sunny,overcast,random $S
$BIN eval detections --data out/street-neg3 --model out/train-hn/q/polygon24-int8.onnx --save-predictions out/neg3-preds4.json --json > /dev/null
.venv-train/bin/python models/training/mine_negatives.py --data out/street-neg3 --predictions out/neg3-preds4.json --score 0.3 --out out/hardneg4
D=../../out
MIX=$D/street-train,$D/street-train2,$D/classic-train,$D/street-neg,$D/street-neg2,$D/street-neg3,$D/hardneg4,$D/hardneg4
(cd models/training && ../../.venv-train/bin/python train.py --reps box --init-onnx $D/p24s.onnx --input 352x256 \
    --data $MIX --val $D/street-val --out $D/train-box-zoom --epochs 2 --batch 16 --lr 1e-3 --warmup 0.1 \
    --seed 2141 --augment --zoom 0.4,1.8 --checkpoint-every 100)
(cd models/training && ../../.venv-train/bin/python train.py --reps polygon24 --init-onnx $D/p24s.onnx --input 352x256 \
    --data $MIX --val $D/street-val --out $D/train-zoom --epochs 2 --batch 16 --lr 1e-3 --warmup 0.1 \
    --poly-weight 10 --lower-rays 2 --vertex-weight 1 --seed 2140 --augment --zoom 0.4,1.8 --checkpoint-every 100)
for r in train-box-zoom:box train-zoom:polygon24; do
  .venv-train/bin/python models/training/export.py --checkpoint out/${r%%:*}/best.pt --out out/${r%%:*} --frames out/synth-test/images
done
# Stage 6 (2026-12-21, night; models/README.md): polygon24 from stage 5's graph, on 800 new
# street scenes (seed 109), 500 new distractor-only scenes (seed 110) with the frames stage 5
# fires on, and windows of 1/1.75 of a frame around what stage 5 fires on with --tiles 2x2
# (mine_negatives.py --windows), twice; run 1 (a) 2 epochs at 5e-4, then run 2 from (a)'s export
# with --pedestrian-weight 1.7, 2 epochs at 3e-4. (Run then from the fp16-stored stage-5 graph
# as committed, models/polygon24.onnx, run 1 at --threads 1 beside a run with --pedestrian-weight 3
# (docs/training.md); here from
# stage 5's fp32 export, which differs from it by the fp16 rounding of its weights.)
S="--width 640 --height 483"
[ -f out/street-train3/annotations.json ] || $BIN synth --out out/street-train3 --scenes 800 --seed 109 --style sunny,overcast,random $S
[ -f out/street-neg4/annotations.json ] || $BIN synth --out out/street-neg4 --scenes 500 --seed 110 --style sunny,overcast,random --scenario distractors $S
.venv-train/bin/python models/training/export.py --checkpoint out/train-zoom/best.pt --out out/train-zoom --frames out/synth-test/images
$BIN eval detections --data out/street-neg4 --model out/train-zoom/polygon24.onnx --save-predictions out/neg4-preds.json --json > /dev/null
$BIN eval detections --data out/street-neg4 --model out/train-zoom/polygon24.onnx --tiles 2x2 --save-predictions out/neg4-preds-2x2.json --json > /dev/null
.venv-train/bin/python models/training/mine_negatives.py --data out/street-neg4 --predictions out/neg4-preds.json --score 0.3 --out out/hardneg5
.venv-train/bin/python models/training/mine_negatives.py --data out/street-neg4 --predictions out/neg4-preds-2x2.json --score 0.3 --windows 1.75 --per-frame 2 --out out/hardwin5
MIX6=$D/street-train3,$D/classic-train,$D/street-neg4,$D/hardneg5,$D/hardwin5,$D/hardwin5
C6="--reps polygon24 --input 352x256 --data $MIX6 --val $D/street-val --epochs 2 --batch 16 --warmup 0.1 --poly-weight 10 --lower-rays 2 --vertex-weight 1 --augment --zoom 0.5,1.8 --checkpoint-every 100"
(cd models/training && ../../.venv-train/bin/python train.py $C6 --init-onnx $D/train-zoom/polygon24.onnx --lr 5e-4 --out $D/train6a --seed 2160)
.venv-train/bin/python models/training/export.py --checkpoint out/train6a/best.pt --out out/train6a --frames out/synth-test/images
(cd models/training && ../../.venv-train/bin/python train.py $C6 --init-onnx $D/train6a/polygon24.onnx --lr 3e-4 --pedestrian-weight 1.7 --out $D/train6c --seed 2161)
.venv-train/bin/python models/training/export.py --checkpoint out/train6c/best.pt --out out/train6c --frames out/synth-test/images
# The bundled graphs (models/README.md): each fp32 export stored as fp16, and its int8 form.
mkdir -p out/bundle
cp out/train-oriented_box-352/oriented_box.onnx out/train-ellipse-352/ellipse.onnx out/train-box-zoom/box.onnx out/train6c/polygon24.onnx out/bundle/
for m in box oriented_box ellipse polygon24; do
  .venv/bin/python scripts/compact-graph.py out/bundle/$m.onnx models/$m.onnx --check out/street-test/images
done
.venv/bin/python models/training/quantize.py --calib out/calib-mix --frames 64 --out models/int8 out/bundle/*.onnx
# Stage 7 (2026-12-22; models/README.md): polygon24 at 416x320, from stage 6's graph as bundled
# above, on street scenes with detailed people and hard negatives mined again from that graph
# (docs/training.md, runs 9a and 10a). It replaces models/polygon24.onnx and its int8 form.
$BIN synth --out out/street-train4 --scenes 800 --seed 111 --style sunny,overcast,random --people detailed $S
$BIN synth --out out/people-val --scenes 60 --seed 112 --style sunny,overcast,random --people detailed $S
$BIN synth --out out/people-test --scenes 60 --seed 4243 --style sunny,overcast,random --people detailed
$BIN synth --out out/people-dusk --scenes 60 --seed 4244 --style dusk --people detailed
$BIN eval detections --data out/street-neg4 --model models/polygon24.onnx --save-predictions out/neg4-b.json --json > /dev/null
$BIN eval detections --data out/street-neg4 --model models/polygon24.onnx --tiles 2x2 --save-predictions out/neg4-b2x2.json --json > /dev/null
.venv-train/bin/python models/training/mine_negatives.py --data out/street-neg4 --predictions out/neg4-b.json --score 0.3 --out out/hardneg8
.venv-train/bin/python models/training/mine_negatives.py --data out/street-neg4 --predictions out/neg4-b2x2.json --score 0.3 --windows 1.75 --per-frame 2 --out out/hardwin8
MIX7=$D/street-train4,$D/classic-train,$D/street-neg4,$D/hardneg8,$D/hardwin8,$D/hardwin8
(cd models/training && ../../.venv-train/bin/python train.py --reps polygon24 --input 416x320 --data $MIX7 --val $D/people-val \
    --epochs 2 --batch 16 --warmup 0.1 --poly-weight 10 --lower-rays 2 --vertex-weight 1 --augment --zoom 0.5,1.8 --checkpoint-every 100 \
    --init-onnx ../../models/polygon24.onnx --lr 5e-4 --pedestrian-weight 1.7 --out $D/train10a --seed 2200)
.venv-train/bin/python models/training/export.py --checkpoint out/train10a/best.pt --out out/train10a --frames out/synth-test/images
cp out/train10a/polygon24.onnx out/bundle/polygon24.onnx
.venv/bin/python scripts/compact-graph.py out/bundle/polygon24.onnx models/polygon24.onnx --check out/street-test/images
.venv/bin/python models/training/quantize.py --calib out/calib-mix --frames 64 --out models/int8 out/bundle/polygon24.onnx
