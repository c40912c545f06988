# A small CPU run for smoke tests: tiny preset, UNet + FiLM, T_o = 2.
policy:
  arch: unet_film
  preset: tiny
  context: 2
train:
  steps: 2000
  batch_size: 16
  warmup_steps: 100
  val_every: 500
