# The paper's grasp-and-return grid on a CPU, with state observations: T_o = 4, 8, 16, 24, 48 at
# N = 24 and N/2 = 12 scripted demos (the paper also trains T_o = 20; the split it shows falls between
# 24 and 48, which this grid brackets), 100 trials per cell (50 per side), the quickstart's training
# recipe (eval/experiments/quickstarts/grasp-return.yaml). The demos' side gap is 34-36 frames (200 demos, scene version 2): T_o <= 24
# cannot see which mat the brick came from when it must act on it, T_o = 48 can. Two cells at a time;
# README, "Grasp-and-return on the paper's grid", has the measured table and plot.
task: grasp-return
out: runs/sweep-grasp-return-cpu
data: {n: [24, 12], seed: 0, images: false, workers: 2}
train:
  arch: [unet_xattn]
  obs: state
  context: [4, 8, 16, 24, 48]
  history: [fixed]
  seeds: [0]
  policy: {preset: tiny, past: "short:16", prediction_type: sample}
  train: {steps: 1600, batch_size: 32, lr: 1.0e-3, warmup_steps: 100, val_every: 800, action_val_windows: 8}
  threads: 1
eval: {trials: 100, workers: 2, checkpoints: latest, time_limit: 20, batch: 25}
jobs: 2
claims:   # judged on the results (lcdp sweep prints them; results.json `claims`)
  - {cell: {context: 48, data: 24}, versus: {context: 24, data: 24}, metric: task_success, alpha: 0.05,
     says: "at N = 24, T_o = 48 beats T_o = 24 on the same trials (paired, exact McNemar)"}
