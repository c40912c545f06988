# Variable-history training (Algorithm 1) against its baselines on push-and-return at T_o = 80, with
# the paper's pairings of schedule and past-action horizon:
#   naive        fixed history (T_o = 80 only), full past prediction (all 80 past actions)
#   progressive  progressive schedule over c = 4 .. 80, short past prediction (4 past actions)
#   sprinkle     random sprinkle (p = 0.8 on T_o), full past prediction
#   short        the short-context reference, T_o = 4, fixed, full past
# Data N/2 (the low-data regime, where naive scaling drops) and N, 200k steps, 200 trials per cell;
# for a GPU cluster.
task: push-return
out: runs/sweep-push-return-vht
# scripted demos with 8 mm execution noise (DART), as the push-and-return quickstart (README)
data: {n: [24, 48], seed: 0, images: true, workers: 8, execution_noise: 0.008}
train:
  arch: [unet_xattn]
  obs: image
  context: [80]
  history: [fixed]
  past: [full]
  seeds: [0]
  policy: {preset: paper, min_context: 4}
  train: {steps: 200000, batch_size: 64, device: cuda, workers: 8, val_every: 5000}
eval: {trials: 200, workers: 8, checkpoints: all, device: cuda}
groups:
  short: {context: [4]}
  naive: {}
  progressive: {history: [progressive], past: ["short:4"]}
  sprinkle: {history: [random_sprinkle]}
