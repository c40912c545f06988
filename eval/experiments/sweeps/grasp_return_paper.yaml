# The paper's grasp-and-return grid: UNet + cross-attention from images, data N/2, N, 2N (N = 24),
# context lengths 4..48, 100k steps, 200 trials per cell. The demos' side gap (the last frame that
# shows which mat the brick came from -> the first action that depends on it) is 34-36 frames (200 demos, scene version 2), so
# T_o <= 24 cannot see the side when it must act on it and T_o = 48 can.
task: grasp-return
out: runs/sweep-grasp-return-paper
data: {n: [12, 24, 48], seed: 0, images: true, workers: 8}
train:
  arch: [unet_xattn]
  obs: image
  context: [4, 8, 16, 20, 24, 48]
  history: [fixed]
  seeds: [0]
  policy: {preset: paper}
  train: {steps: 100000, batch_size: 64, device: cuda, workers: 8, val_every: 5000}
eval: {trials: 200, workers: 8, checkpoints: all, device: cuda}
