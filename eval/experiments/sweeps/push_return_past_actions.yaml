# Past-action prediction on and off (the paper's past-token study, UNet + cross-attention): `full`
# predicts the T_o past actions with the future (Diffusion Policy's default), `short:1` only the
# action at the current frame and the future, i.e. no past actions. Short and long contexts, data
# N/2 and N, 200k steps, 200 trials per cell; for a GPU cluster.
task: push-return
out: runs/sweep-push-return-past-actions
# scripted demos with 8 mm execution noise (DART), as the push-and-return quickstart (README)
data: {n: [24, 48], seed: 0, images: true, workers: 8, execution_noise: 0.008}
train:
  arch: [unet_xattn]
  obs: image
  context: [4, 8, 32, 80]
  history: [fixed]
  past: [full, "short:1"]
  seeds: [0]
  policy: {preset: paper}
  train: {steps: 200000, batch_size: 64, device: cuda, workers: 8, val_every: 5000}
eval: {trials: 200, workers: 8, checkpoints: all, device: cuda}
