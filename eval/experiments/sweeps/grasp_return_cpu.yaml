# The quickstart's grid with one more context: T_o = 48, the paper's longest grasp-and-return
# context, is shorter than this scene's side gap (64-69 frames), so it completes the manipulation
# more often than T_o = 4 but returns to a mat at chance; T_o = 84 spans the gap. State policies,
# CPU, two cells at a time (about 40 minutes on two cores).
task: grasp-return
out: runs/sweep-grasp-return-cpu
data: {n: [24], seed: 0, images: false, workers: 2}
train:
  arch: [unet_xattn]
  obs: state
  context: [4, 48, 84]
  history: [fixed]
  seeds: [0]
  policy: {preset: tiny, past: "short:16", prediction_type: sample}
  train: {steps: 1600, batch_size: 32, lr: 1.0e-3, warmup_steps: 100, val_every: 800, action_val_windows: 8}
  threads: 1
eval: {trials: 100, workers: 2, checkpoints: latest, time_limit: 25, batch: 25}
jobs: 2
