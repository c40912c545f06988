# `lcdp quickstart` (the default): the paper's memory result on grasp-and-return, state observations,
# on a CPU. 24 scripted demos; UNet + cross-attention policies (tiny preset) at T_o = 4, which cannot
# see which mat the brick came from, and T_o = 48, the paper's longest grasp-and-return context and
# the smallest of its contexts {4, 8, 16, 20, 24, 48} that spans the demos' side gap (34-36 frames over 200 demos of scene version 2).
# Both train at once (one core each), then 100 trials each (50 per side, 20 s each: the demos take
# 8-12.5 s), 25 trials at a time per worker with one batched denoiser call per tick.
task: grasp-return
out: runs/quickstart
data: {n: [24], seed: 0, images: false, workers: 2}
train:
  arch: [unet_xattn]
  obs: state
  context: [4, 48]
  history: [fixed]
  seeds: [0]
  # sample prediction and lr 1e-3: see README, "What the quickstart chose, and why"; the long policy
  # predicts 16 past actions (a context within 16 predicts all of its past)
  policy: {preset: tiny, past: "short:16", prediction_type: sample}
  train: {steps: 1600, batch_size: 32, lr: 1.0e-3, warmup_steps: 100, val_every: 800, action_val_windows: 8}
  threads: 1
eval: {trials: 100, workers: 2, checkpoints: latest, time_limit: 20}
jobs: 2
quickstart:
  minutes: 10
  gap: memory_gap_side
  # Each claim is judged at every training seed (`lcdp quickstart --seeds N`; one seed by default).
  claims:
    - {cell: {context: 4}, metric: contextual_success, contains: 0.5, every_seed: true,
       says: "T_o = 4 cannot remember the side (contextual success a coin flip)"}
    - {cell: {context: 4}, metric: side_fisher_p, at_least: 0.05, every_seed: true,
       says: "T_o = 4 returns independently of the origin side (Fisher p >= 0.05)"}
    - {cell: {context: 4}, metric: pass_through, at_most: 0.1, every_seed: true,
       says: "T_o = 4 visits neutral before returning (pass-throughs <= 10% of trials)"}
    - {cell: {context: 48}, metric: task_success, at_least: 0.85, every_seed: true,
       says: "T_o = 48 remembers it and does the task"}
    - {cell: {context: 48}, metric: contextual_success, at_least: 0.9, every_seed: true,
       says: "T_o = 48 returns the completed manipulations to the right mat"}
    - {cell: {context: 48}, versus: {context: 4}, metric: task_success, alpha: 0.05, every_seed: true,
       says: "T_o = 48 beats T_o = 4 on the same trials (paired)"}
