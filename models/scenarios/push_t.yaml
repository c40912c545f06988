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
  start_xy: [0.0, -0.2]           # the pusher's start, in every episode
  # The T's start: its origin (where the stem meets the bar) uniform in this region, its yaw uniform
  # in [-180, 180) degrees, resampled while it covers more than `goal_clearance` of the goal or comes
  # within 2 cm of the pusher. The region keeps every start solvable: the T (at most 8.5 cm from its
  # origin) stays 3.5 cm or more inside the workspace on every side, room for the pusher (r = 1.5 cm)
  # to get behind it and push from any side; the scripted expert reaches the goal from 100 of 100
  # seeded starts (README, "Scripted push-T expert").
  spawn_region: {x: [-0.15, 0.15], y: [-0.12, 0.02]}
  goal_clearance: 0.5            # resample spawns covering more than this fraction of the goal
  success_fraction: 0.95         # success: the T covers >= 95% of the goal region's area at a policy step
  time_limit: 60.0               # s; the episode also ends at success or when the T leaves the table
  control_rate: 10.0
  workspace: {x: [-0.34, 0.34], y: [-0.24, 0.24]}
  pd_gains: {kp: 400.0, kd: 40.0}
