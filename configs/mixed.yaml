# Stage 3 (the official "sintel" stage, which crashes at v1 HEAD): 40x Sintel clean + 40x Sintel final
# + 200x KITTI + 10x HD1K + Things clean + final, crop 320x896 (spec 7.3). Fine-tunes the things weights.
out_dir: runs/mixed
max_steps: 100000
checkpoint_every: 2000
precision: bf16
init: runs/things/checkpoints/best.pt
model:
  variant: neuflow_v1
data:
  source: mixed
  root: datasets           # holds Sintel/, KITTI/, HD1K/, FlyingThings3D/
  crop: [320, 896]
  batch_size: 16
  num_workers: 8
optim:
  lr: 2.0e-4
  weight_decay: 1.0e-4
schedule:
  kind: step
val:
  every: 2000
  sets: [sintel, kitti, motorcycle]
  best: sintel/epe
