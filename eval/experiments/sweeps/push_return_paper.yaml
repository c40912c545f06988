# The paper's push-and-return grid: UNet + cross-attention from images, three data scales
# (N/2, N, 2N with N = 48), context lengths 4..80, 200k steps, 200 trials per cell.
# Meant for a GPU cluster: `lcdp sweep eval/experiments/sweeps/push_return_paper.yaml --print-commands`.
task: push-return
out: runs/sweep-push-return-paper
# scripted demos with 8 mm execution noise (DART), as the push-and-return quickstart (README)
data: {n: [24, 48, 96], seed: 0, images: true, workers: 8, execution_noise: 0.008}
train:
  arch: [unet_xattn]
  obs: image
  context: [4, 8, 32, 48, 60, 72, 80]
  history: [fixed]
  seeds: [0]
  policy: {preset: paper}
  train: {steps: 200000, batch_size: 64, device: cuda, workers: 8, val_every: 5000}
eval: {trials: 200, workers: 8, checkpoints: all, device: cuda}
