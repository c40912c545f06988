# push-T: push the T block until it covers >= 95% of the goal region.
directives:
- add_model: {name: table, file: package://lcdp/pushing/table.sdf}
- add_weld: {parent: world, child: table::table_top}
- add_model: {name: goal, file: package://lcdp/pushing/push_t_goal.sdf}
- add_weld:
    parent: world
    child: goal::goal
    X_PC: {translation: [0.0, 0.06, 0.0], rotation: !Rpy {deg: [0, 0, 45]}}
- add_model: {name: pusher, file: package://lcdp/pushing/pusher.sdf}
- add_weld: {parent: world, child: pusher::base}
- add_model: {name: t_block, file: package://lcdp/pushing/t_block.sdf}

plant_config:
  time_step: 0.005
  contact_model: point
  discrete_contact_approximation: lagged

cameras:
  overhead:
    name: overhead
    width: 128
    height: 128
    fps: 10
    focal: !FovDegrees {y: 38}
    X_PB:
      translation: [0.0, -0.02, 0.95]
      rotation: !Rpy {deg: [180, 0, 0]}
    renderer_name: vtk
    background: {rgba: [0.55, 0.62, 0.7, 1.0]}
    depth: false
  wrist:
    name: wrist
    width: 128
    height: 128
    fps: 10
    focal: !FovDegrees {y: 60}
    X_PB:
      base_frame: pusher::wrist_camera
    renderer_name: vtk
    background: {rgba: [0.55, 0.62, 0.7, 1.0]}
    depth: false

task:
  name: push-t
  object_model: t_block
  robot_model: pusher
  marker_model: goal
  modes: [default]
  goal_marker: goal
  start_xy: [0.0, -0.2]
  spawn_region: {x: [-0.15, 0.15], y: [-0.12, 0.02]}
  goal_clearance: 0.5            # resample spawns covering more than this fraction of the goal
  success_fraction: 0.95         # of the goal region covered by the T
  time_limit: 60.0
  control_rate: 10.0
  workspace: {x: [-0.34, 0.34], y: [-0.24, 0.24]}
  pd_gains: {kp: 400.0, kd: 40.0}
