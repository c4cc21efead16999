# Stage 4 (crashes at v1 HEAD): KITTI 2015 training, 200 pairs, crop 320x1152, scale -0.2..0.4, no flip.
# Fine-tunes the mixed weights. KITTI has no held-out split here: validate on Motorcycle (and KITTI
# train, which is the training data, as a sanity check).
out_dir: runs/kitti
max_steps: 50000
checkpoint_every: 2000
precision: bf16
init: runs/mixed/checkpoints/best.pt
model:
  variant: neuflow_v1
data:
  source: kitti
  root: datasets           # holds KITTI/
  crop: [320, 1152]
  batch_size: 8
  num_workers: 8
optim:
  lr: 2.0e-4
  weight_decay: 1.0e-4
schedule:
  kind: step
val:
  every: 2000
  sets: [kitti, motorcycle]
  best: motorcycle/epe
