# push-and-return, UNet + cross-attention at T_o = 80 with progressive variable-history training and
# short past prediction (the paper's recipe for the low-data regime). Flags override these values:
#   lcdp train --config policy/configs/push_return_xattn_vht.yaml --data DATA --out OUT
policy:
  arch: unet_xattn
  preset: paper
  obs: image
  context: 80
  past: short:4
  min_context: 4
train:
  task: push-return
  steps: 200000
  batch_size: 64
  lr: 1.0e-4
  warmup_steps: 500
  history: progressive
  sprinkle_p: 0.8
  val_every: 5000
