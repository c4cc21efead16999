# Stage 2: FlyingThings3D clean + final (spec 7.3: crop 384x768, scale -0.4..0.8, flips), the only stage
# the official code runs as shipped. README command: batch 64, lr 2e-4, wd 1e-4, val every 2000 steps,
# max flow 400; validation on Things TEST clean (1024 pairs) and Sintel train final.
out_dir: runs/things
max_steps: 200000
checkpoint_every: 2000
precision: bf16
init: null                 # e.g. runs/chairs/checkpoints/best.pt for the paper's chairs -> things schedule
model:
  variant: neuflow_v1
data:
  source: things
  root: datasets           # holds FlyingThings3D/
  crop: [384, 768]
  batch_size: 16
  num_workers: 8
optim:
  lr: 2.0e-4
  weight_decay: 1.0e-4
schedule:
  kind: step
loss:
  max_flow: 400
val:
  every: 2000
  sets: [things, sintel, motorcycle]
  max_images: 1024
  best: sintel/epe
