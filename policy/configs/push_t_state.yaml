# push-T, state observations, T_o = 2: the push-T quickstart's recipe (eval/experiments/quickstarts/
# push-t.yaml), used for the push-T diagnosis in README ("Push-T: the diagnosis"). Flags override it:
#   lcdp train --config policy/configs/push_t_state.yaml --data DATA --steps S --batch-size B --out OUT
# With 6000 steps of batch 128 on 160 demos recorded with 8 mm of DART execution noise it reaches
# score 0.83 and success 0.61 over 100 trials (`lcdp bench push-t` runs exactly that).
policy:
  arch: unet_xattn
  preset: tiny
  obs: state
  context: 2
  prediction_type: sample
  norm_min_half: 0.005
train:
  task: push-t
  lr: 1.0e-3
  warmup_steps: 100
  action_val_windows: 8
  keep_top: 20
