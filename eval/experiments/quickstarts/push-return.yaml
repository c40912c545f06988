# `lcdp quickstart --task push-return`: the paper's memory result on push-and-return, state
# observations, on a CPU. 48 scripted demos (24 per side, the paper's N); UNet + cross-attention
# policies (tiny preset) at T_o = 4, which cannot see which marker the block came from when it must
# act on it, and T_o = 32, the smallest of the paper's push-and-return contexts that spans the memory
# gap (G = 20-21 frames). Both train at once (one core each), then 100 trials each (50 per side), 25
# trials at a time per worker with one batched denoiser call per tick. The demos are recorded with
# execution noise (DART, 8 mm, `lcdp datagen --execution-noise`): the expert's pushes are executed
# perturbed and recorded as commanded, so the demos show the corrections a policy needs when its own
# pushes drift (README, "Push-and-return"; in scene version 2's diagonal pushes 4 mm left the short
# policy completing 7 of 100 manipulations, 8 mm 46).
task: push-return
out: runs/quickstart-push-return
data: {n: [48], seed: 0, images: false, workers: 2, execution_noise: 0.008}
train:
  arch: [unet_xattn]
  obs: state
  context: [4, 32]
  history: [fixed]
  seeds: [0]
  # sample prediction and lr 1e-3 as in the grasp-and-return quickstart (README, "What the quickstart
  # chose, and why"); the long policy predicts 16 past actions. 6000 steps: at 4000 the T_o = 4
  # policy's action-matching error was still falling (README, "Push-and-return")
  policy: {preset: tiny, past: "short:16", prediction_type: sample, norm_min_half: 0.005}
  train: {steps: 6000, batch_size: 32, lr: 1.0e-3, warmup_steps: 100, val_every: 3000, action_val_windows: 8}
  threads: 1
eval: {trials: 100, workers: 2, checkpoints: latest, time_limit: 35}
jobs: 2
quickstart:
  minutes: 29
  gap: memory_gap
  # Each claim is judged at every training seed (`lcdp quickstart --seeds N`; one seed by default).
  claims:
    - {cell: {context: 4}, metric: contextual_success, contains: 0.5, every_seed: true,
       says: "T_o = 4 cannot remember the side (contextual success a coin flip)"}
    - {cell: {context: 4}, metric: side_fisher_p, at_least: 0.05, every_seed: true,
       says: "T_o = 4 returns independently of the origin side (Fisher p >= 0.05)"}
    - {cell: {context: 4}, metric: pass_through, at_most: 0.1, every_seed: true,
       says: "T_o = 4 visits neutral before returning (pass-throughs <= 10% of trials)"}
    - {cell: {context: 4}, metric: manipulation_completion, at_least: 0.8, every_seed: true,
       says: "T_o = 4 still pushes the block to the center and back"}
    - {cell: {context: 32}, metric: contextual_success, at_least: 0.9, every_seed: true,
       says: "T_o = 32 returns the completed manipulations to the right marker"}
    - {cell: {context: 32}, metric: task_success, at_least: 0.7, every_seed: true,
       says: "T_o = 32 remembers the side and does the task"}
    - {cell: {context: 32}, versus: {context: 4}, metric: task_success, alpha: 0.05, every_seed: true,
       says: "T_o = 32 beats T_o = 4 on the same trials (paired)"}
