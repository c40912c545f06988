# Variable-history training (Algorithm 1) against naive scaling at T_o = 80, low-data regime (N/2).
task: push-return
out: runs/sweep-push-return-vht
data: {n: [24], seed: 0, images: true, workers: 8}
train:
  arch: [unet_xattn]
  obs: image
  context: [80]
  history: [fixed, random_sprinkle, progressive]
  seeds: [0]
  policy: {preset: paper, min_context: 4, past: "short:4"}
  train: {steps: 200000, batch_size: 64, device: cuda, workers: 8, val_every: 5000}
eval: {trials: 200, workers: 8, checkpoints: all, device: cuda}
