# push-return-wide: lcdp's push-and-return scenario with the markers on one line and the spawn markers
# 0.25 m from the center (wide_markers.sdf, found through the package.xml beside this file). The block spawns at the left
# or right marker; push it to the center marker, wait at the neutral location, then push it back to
# the marker it came from.
# The scene is mirror-symmetric about the plane x = 0 (see lcdp.envs.mirror).
directives:
- add_model: {name: table, file: package://lcdp/pushing/table.sdf}
- add_weld: {parent: world, child: table::table_top}
- add_model: {name: markers, file: package://lcdp_wide_push/wide_markers.sdf}
- add_weld: {parent: world, child: markers::markers}
- add_model: {name: pusher, file: package://lcdp/pushing/pusher.sdf}
- add_weld: {parent: world, child: pusher::base}
- add_model: {name: block, file: package://lcdp/pushing/block.sdf}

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
  name: push-return-wide
  object_model: block
  robot_model: pusher
  marker_model: markers
  modes: [left, right]
  spawn_markers: {left: left, right: right}
  center_marker: center
  neutral_xy: [0.0, -0.17]
  neutral_tolerance: 0.01        # m: "at neutral" radius for the task monitor
  start_xy: [0.0, -0.17]         # the pusher starts at neutral in both modes
  spawn_position_noise: 0.008    # m, uniform per axis around the spawn marker
  spawn_yaw_noise_deg: 5.0
  at_marker_fraction: 0.95       # of the object's footprint inside the marker
  time_limit: 50.0
  control_rate: 10.0
  workspace: {x: [-0.34, 0.34], y: [-0.24, 0.24]}
  pd_gains: {kp: 400.0, kd: 40.0}
