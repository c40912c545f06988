# push-T, state observations, T_o = 2: the push-T quickstart's recipe (eval/experiments/quickstarts/
# push-t.yaml), used for the push-T diagnosis in README ("Push-T: the diagnosis"). Flags override it:
#   lcdp train --config policy/configs/push_t_state.yaml --data DATA --steps S --batch-size B --out OUT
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
