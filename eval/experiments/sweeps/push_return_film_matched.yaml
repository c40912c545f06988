# UNet + FiLM with as many parameters as UNet + cross-attention (the paper's architecture comparison
# with the size difference taken out): FiLM's conditioning grows with T_o, so its UNet widths are
# set per context so that its total (encoders included) is within 0.2% of cross-attention's 151.6M,
# counted with `lcdp train --dry-run --task push-return --preset paper --arch A --context T [...]`:
#   cross-attention, T_o = 4 and 80:                 151,620,930
#   FiLM T_o = 4,  down_dims [352, 704, 1416]:        151,554,412   (default widths: 92.8M)
#   FiLM T_o = 80, down_dims [176, 352, 680]:         151,806,108   (default widths: 234.5M)
# Data N/2 and N, 200k steps, 200 trials per cell; for a GPU cluster
# (`lcdp sweep eval/experiments/sweeps/push_return_film_matched.yaml --print-commands`).
task: push-return
out: runs/sweep-push-return-film-matched
# scripted demos with 8 mm execution noise (DART), as the push-and-return quickstart (README)
data: {n: [24, 48], seed: 0, images: true, workers: 8, execution_noise: 0.008}
train:
  arch: [unet_xattn]
  obs: image
  context: [4, 80]
  history: [fixed]
  seeds: [0]
  policy: {preset: paper}
  train: {steps: 200000, batch_size: 64, device: cuda, workers: 8, val_every: 5000}
eval: {trials: 200, workers: 8, checkpoints: all, device: cuda}
groups:
  xattn: {}
  film_matched_T4: {arch: [unet_film], context: [4], policy: {preset: paper, down_dims: [352, 704, 1416]}}
  film_matched_T80: {arch: [unet_film], context: [80], policy: {preset: paper, down_dims: [176, 352, 680]}}
