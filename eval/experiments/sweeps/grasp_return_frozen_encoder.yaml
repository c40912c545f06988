# Frozen vs trainable observation encoder, with and without past-token verification (the paper's
# "Revisiting Past-Token Prediction"): the `frozen` cells take the encoder of the short-context
# (T_o = 4) policy trained on the same data, its checkpoint that scored best in evaluation, freeze it
# and train on its cached embeddings; the `trainable` cells train their encoder from scratch. All
# predict the full past. Each long-context policy is evaluated twice: without verification and with
# K = 8 chunks sampled per replanning, the one whose past actions best match the executed ones kept.
# Data N/2 and N, 100k steps, 200 trials per evaluation; for a GPU cluster
# (`lcdp sweep eval/experiments/sweeps/grasp_return_frozen_encoder.yaml --print-commands`: the frozen
# cells' lines come after their encoder's and resolve its best checkpoint when they run).
task: grasp-return
out: runs/sweep-grasp-return-frozen-encoder
data: {n: [12, 24], seed: 0, images: true, workers: 8}
train:
  arch: [unet_xattn]
  obs: image
  context: [48]   # the paper's longest grasp-and-return context; it spans this scene's side gap (34-36 frames over 200 demos of scene version 2)
  history: [fixed]
  seeds: [0]
  policy: {preset: paper, past: full}
  train: {steps: 100000, batch_size: 64, device: cuda, workers: 8, val_every: 5000}
eval: {trials: 200, workers: 8, checkpoints: all, device: cuda, verify: [0, 8]}
groups:
  short: {context: [4], verify: [0]}
  trainable: {}
  frozen: {encoder_from: short, encoder_checkpoint: best}
