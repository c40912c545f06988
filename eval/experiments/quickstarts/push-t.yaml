# `lcdp quickstart --task push-t`: the paper's push-T finding on a CPU, state observations. On a task
# that short contexts solve, naively scaling the context from T_o = 2 to T_o = 20 costs performance
# when data is scarce, less so with more data, and variable-history training (progressive, short
# past prediction) at T_o = 20 recovers it. Scripted demos at two scales, N = 40 and N = 160; UNet +
# cross-attention policies (tiny preset): the naive group at T_o = 2 and 20 (full past prediction,
# as the paper trains a single context), and the variable-history group at T_o = 20. Two cells train
# at once (one core each); each is scored on 50 trials, 25 at a time per worker with one batched
# denoiser call per tick. Besides the success rate the table shows the mean final goal coverage and
# diffusion_policy's push-T score (README, "The push-T metric").
task: push-t
out: runs/quickstart-push-t
data: {n: [40, 160], seed: 0, images: false, workers: 2}
train:
  arch: [unet_xattn]
  obs: state
  context: [2, 20]
  history: [fixed]
  seeds: [0]
  policy: {preset: tiny, prediction_type: sample, norm_min_half: 0.005}
  train: {steps: 3000, batch_size: 32, lr: 1.0e-3, warmup_steps: 100, val_every: 1500, action_val_windows: 8}
  threads: 1
groups:
  naive: {}
  vht: {context: [20], history: [progressive], policy: {past: "short:2", min_context: 2}}
eval: {trials: 50, workers: 2, checkpoints: latest}
jobs: 2
quickstart:
  minutes: 40
  claims:
    - {cell: {context: 2, data: 40}, versus: {context: 20, data: 40, history: fixed}, metric: task_success,
       at_least: 0.0, says: "at N = 40, naive T_o = 20 does no better than T_o = 2 (the paper: it drops)"}
    - {cell: {context: 20, data: 160, history: fixed}, versus: {context: 20, data: 40, history: fixed},
       metric: task_success, at_least: 0.0, says: "more data helps the naive T_o = 20 policy"}
    - {cell: {context: 20, data: 40, history: progressive}, versus: {context: 20, data: 40, history: fixed},
       metric: task_success, at_least: 0.0, says: "at N = 40, variable history recovers what naive scaling lost"}
