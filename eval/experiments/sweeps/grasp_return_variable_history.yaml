# Variable-history training (Algorithm 1) against its baselines on grasp-and-return at T_o = 48 (the
# paper's longest grasp-and-return context, which spans this scene's 34-36 frame side gap), with the
# paper's pairings of schedule and past-action horizon:
#   naive        fixed history, full past prediction (all T_o past actions)
#   progressive  progressive schedule over c = 4 .. T_o, short past prediction (4 past actions)
#   sprinkle     random sprinkle (p = 0.8 on T_o), full past prediction (the paper's best here)
#   short        the short-context reference, T_o = 4, fixed, full past
# Data N/2 and N (N = 24), 100k steps, 200 trials per cell; for a GPU cluster.
task: grasp-return
out: runs/sweep-grasp-return-vht
data: {n: [12, 24], seed: 0, images: true, workers: 8}
train:
  arch: [unet_xattn]
  obs: image
  context: [48]
  history: [fixed]
  past: [full]
  seeds: [0]
  policy: {preset: paper, min_context: 4}
  train: {steps: 100000, batch_size: 64, device: cuda, workers: 8, val_every: 5000}
eval: {trials: 200, workers: 8, checkpoints: all, device: cuda}
groups:
  short: {context: [4]}
  naive: {}
  progressive: {history: [progressive], past: ["short:4"]}
  sprinkle: {history: [random_sprinkle]}
