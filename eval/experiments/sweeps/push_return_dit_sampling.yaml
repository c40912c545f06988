# DiT with more sampling steps than the UNets: the paper evaluates its (non-causal, enlarged) DiT with
# additional DDIM steps so that sampling error cannot explain its failures. The UNets sample with 10
# DDIM steps (the default); the DiT here with 10 (as in push_return_architectures.yaml) and with 50.
# `num_inference_steps` is part of the policy config (validation's action-matching error uses it too),
# so each DiT setting is its own training run. Data N/2 and N, T_o = 4 and 80, 200k steps, 200 trials.
task: push-return
out: runs/sweep-push-return-dit-sampling
# scripted demos with 8 mm execution noise (DART), as the push-and-return quickstart (README)
data: {n: [24, 48], seed: 0, images: true, workers: 8, execution_noise: 0.008}
train:
  arch: [dit]
  obs: image
  context: [4, 80]
  history: [fixed]
  seeds: [0]
  policy: {preset: paper}
  train: {steps: 200000, batch_size: 64, device: cuda, workers: 8, val_every: 5000}
eval: {trials: 200, workers: 8, checkpoints: all, device: cuda}
groups:
  unet: {arch: [unet_xattn, unet_film]}
  dit_ddim10: {}
  dit_ddim50: {policy: {preset: paper, num_inference_steps: 50}}
