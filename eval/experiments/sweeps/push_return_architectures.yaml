# Architecture comparison on push-and-return (the paper's cross-attention section): FiLM, cross
# attention and DiT at a short and a long context, data N/2 and N.
task: push-return
out: runs/sweep-push-return-archs
# scripted demos with 8 mm execution noise (DART), as the push-and-return quickstart (README)
data: {n: [24, 48], seed: 0, images: true, workers: 8, execution_noise: 0.008}
train:
  arch: [unet_film, unet_xattn, dit]
  obs: image
  context: [4, 80]
  history: [fixed]
  seeds: [0]
  policy: {preset: paper}
  train: {steps: 200000, batch_size: 64, device: cuda, workers: 8, val_every: 5000}
eval: {trials: 200, workers: 8, checkpoints: all, device: cuda}
