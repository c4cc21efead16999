# Stage 1 of the paper's schedule: FlyingChairs (spec 7.3: crop 384x512, scale -0.1..1.0, flips).
# Official optimiser settings (README command): AdamW lr 2e-4, wd 1e-4, clip 1.0, x0.7 every 20 validations.
# Iteration counts are not given by the paper or the code; 100k is a common chairs length.
out_dir: runs/chairs
max_steps: 100000
checkpoint_every: 2000
precision: bf16
model:
  variant: neuflow_v1
data:
  source: chairs
  root: datasets           # holds FlyingChairs_release/ (with FlyingChairs_train_val.txt)
  crop: [384, 512]
  batch_size: 16
  num_workers: 8
optim:
  lr: 2.0e-4
  weight_decay: 1.0e-4
schedule:
  kind: step
val:
  every: 2000
  sets: [chairs, motorcycle]
  best: chairs/epe
