# lcdp grasp-and-return scene.
#
# Load the Drake parts with pydrake's yaml_load_typed against a schema whose
# fields are `directives` (list[ModelDirective]), `plant_config`
# (MultibodyPlantConfig) and `cameras` (dict[str, CameraConfig]); read `task`
# separately (e.g. yaml_load_file(path)["task"]). Model files are found through
# the `lcdp` package (models/package.xml).
#
# World frame: z up, the table surface at z = 0, the arm base at the origin
# facing +x. The scene is mirror-symmetric about the plane y = 0 (the x-z
# plane): mats at y = +-0.20, the arm in the middle.

directives:
- add_model:
    name: table
    file: package://lcdp/grasp_return/table.sdf
- add_weld:
    parent: world
    child: table::table_top
    X_PC:
      translation: [0.35, 0.0, 0.0]

- add_model:
    name: mats
    file: package://lcdp/grasp_return/mats.sdf
- add_weld:
    parent: world
    child: mats::mats_base
    X_PC:
      translation: [0.55, 0.0, 0.004]   # the mats' top faces at z = 0.004

- add_model:
    name: iiwa
    file: package://lcdp/iiwa14/iiwa14.sdf
    default_joint_positions:
      iiwa_joint_1: [0.0]
      iiwa_joint_2: [0.45]
      iiwa_joint_3: [0.0]
      iiwa_joint_4: [-1.95]
      iiwa_joint_5: [0.0]
      iiwa_joint_6: [0.741592653589793]
      iiwa_joint_7: [0.0]
- add_weld:
    parent: world
    child: iiwa::iiwa_link_0
    X_PC:
      translation: [0.0, 0.0, 0.0]

- add_model:
    name: wsg
    file: package://lcdp/wsg50/wsg50.sdf
    default_joint_positions:
      left_finger_sliding_joint: [-0.05]
      right_finger_sliding_joint: [0.05]
- add_weld:
    parent: iiwa::iiwa_link_7
    child: wsg::body
    X_PC:
      translation: [0.0, 0.0, 0.09]
      rotation: !Rpy { deg: [90.0, 0.0, 90.0] }

- add_model:
    name: brick
    file: package://lcdp/grasp_return/brick.sdf
    default_free_body_pose:
      brick:
        base_frame: world
        translation: [0.55, 0.20, 0.029]
        rotation: !Rpy { deg: [0.0, 0.0, 0.0] }

# 5 ms steps with hydroelastic contact (compliant brick, rigid everything
# else) and the default `lagged` discrete solver: the brick rests on a mat
# with < 0.01 mm drift, a 40 N grasp holds it through a 15 cm lift in 0.5 s
# with < 0.3 mm slip, and 3 s of arm + gripper + brick run about 7x faster
# than real time on one CPU core (about 4x with both cameras rendering).
# 2 ms also passes every check (about 3x / 2x).
plant_config:
  time_step: 0.005
  contact_model: hydroelastic_with_fallback
  discrete_contact_approximation: lagged

# Drake's drivers, as in the manipulation course's hardware-station scenarios
# (schema: dict[str, Union[IiwaDriver, SchunkWsgDriver, ZeroForceDriver]];
# apply with pydrake.manipulation.ApplyDriverConfigs). Notes:
#  * Drake 1.51 spells the iiwa mode `position_only` (not `position`).
#  * With the bus's URL memq://null the IiwaDriver skips LCM and leaves the
#    SimIiwaDriver's `position` input (system named `iiwa`) for the caller to
#    connect; with a real bus it listens on IIWA_COMMAND and holds the
#    measured position until the first command.
#  * SchunkWsgDriver always goes through LCM (SCHUNK_WSG_COMMAND); before any
#    message it commands a 20 mm opening at 40 N.
model_drivers:
  iiwa: !IiwaDriver
    hand_model_name: wsg
    control_mode: position_only
    lcm_bus: default
  wsg: !SchunkWsgDriver
    lcm_bus: default

cameras:
  overhead:
    name: overhead
    width: 128
    height: 128
    focal: !FovDegrees { y: 42.0 }
    clipping_near: 0.05
    clipping_far: 3.0
    z_far: 3.0        # (depth range; must lie inside the clipping range)
    X_PB:
      base_frame: world
      translation: [0.55, 0.0, 1.0]
      # Looking straight down; image up = +x (away from the arm), image
      # right = -y (the right mat on the right).
      rotation: !Rpy { deg: [180.0, 0.0, -90.0] }
    renderer_name: vtk
    renderer_class: RenderEngineVtk
    background: { rgba: [0.85, 0.85, 0.85, 1.0] }
    fps: 10.0
    rgb: true
    depth: false
  wrist:
    name: wrist
    width: 128
    height: 128
    focal: !FovDegrees { y: 70.0 }
    clipping_near: 0.01
    clipping_far: 3.0
    z_far: 3.0        # (depth range; must lie inside the clipping range)
    X_PB:
      base_frame: wsg::wrist_camera_frame
    renderer_name: vtk
    renderer_class: RenderEngineVtk
    background: { rgba: [0.85, 0.85, 0.85, 1.0] }
    fps: 10.0
    rgb: true
    depth: false

task:
  # Geometry (metres, world frame). Everything is symmetric about y = 0.
  table_top_z: 0.0
  mat_top_z: 0.004
  mat_size: [0.18, 0.18]          # x, y extent of each mat
  mat_centers:                    # (x, y) of each mat's top-face centre
    left: [0.55, 0.20]            # mats::left_mat
    right: [0.55, -0.20]          # mats::right_mat
  # "Moved to center": the brick touches the table inside this rectangle,
  # i.e. the strip of table between the mats' inner edges (y in [-0.11, 0.11])
  # over the mats' x extent (x in [0.46, 0.64]).
  center_region:
    center: [0.55, 0.0]
    size: [0.18, 0.22]
  brick_size: [0.075, 0.05, 0.05]
  brick_mass: 0.05
  # The end-effector frame (grasp centre between the finger pads) and its
  # fixed pose in iiwa_link_7: z_G = approach direction, x_G = closing axis.
  ee_frame: wsg::grasp_frame
  X_7G:
    translation: [0.0, 0.0, 0.1885]
    rpy_deg: [0.0, 0.0, 90.0]
  wsg_opening_range: [0.0, 0.110]   # q_right - q_left
  # The neutral joint configuration (one fixed configuration for both
  # modes): planar (q1 = q3 = q5 = q7 = 0, so it is its own mirror image),
  # gripper pointing straight down (q2 - q4 + q6 = pi), the grasp frame at
  # (0.453, 0, 0.174): close above the center, so the moves to and from it
  # are short, and 10 cm short of it in x, so the overhead camera still sees
  # the whole brick at the center past the wrist.
  q_neutral: [0.0, 0.45, 0.0, -1.95, 0.0, 0.741592653589793, 0.0]
  # Home = q_neutral with the gripper open; X_W_home is the grasp frame's
  # pose there (forward kinematics of q_neutral).
  q_home: [0.0, 0.45, 0.0, -1.95, 0.0, 0.741592653589793, 0.0]
  wsg_home_opening: 0.10
  X_W_home:
    translation: [0.45287, 0.0, 0.17373]
    rpy_deg: [180.0, 0.0, 90.0]
  # Mirroring a configuration across y = 0: q_i -> sign_i * q_i.
  mirror_joint_signs: [-1, 1, -1, 1, -1, 1, -1]

  # ---- Task constants read by envs/grasping.py (GraspScene) -----------------
  name: grasp-return
  modes: [left, right]
  # 2: the policy ticks half a plant step after each multiple of the period
  # (tick_offset_plant_steps below); version 1 ticked on the plant's steps.
  scene_version: 2
  control_rate: 10.0              # Hz, policy rate
  # Observe and command half a plant step (2.5 ms) after each tick of the
  # control period, never on a plant step: on one, floating point decides
  # whether the plant steps once more before the observation or before the
  # controller takes the new action, by the tick's absolute time, and the
  # two modes reach the re-grasp at different times (envs.scene.tick_offset).
  tick_offset_plant_steps: 0.5
  # 60 s: the scripted expert needs 8-12.5 s (two pick-and-places, the trip
  # to neutral and the wait there); the rest is slack for policies.
  time_limit: 60.0
  object_model: brick
  robot_model: iiwa
  gripper_model: wsg
  # Spawn: brick flat on its mat, uniform offset per axis around the mat
  # centre and uniform yaw over a half turn (the brick is symmetric under pi).
  spawn_position_noise: 0.03
  spawn_yaw_range_deg: [-90.0, 90.0]
  # Joint-space PD of the discrete plant (implicit, stable at 5 ms), with
  # gravity compensation as feed-forward. Arm: N m/rad, N m s/rad; fingers: N/m, N s/m.
  arm_pd_gains:
    kp: [2000.0, 2000.0, 1500.0, 1500.0, 600.0, 300.0, 200.0]
    kd: [200.0, 200.0, 120.0, 120.0, 40.0, 20.0, 10.0]
  finger_pd_gains: {kp: 2000.0, kd: 30.0}
  # Differential IK (action -> joint command) at the policy rate.
  diff_ik:
    substeps: 4                   # integration steps per policy period
    joint_velocity_scale: 0.9     # of the iiwa's joint velocity limits
    joint_centering_gain: 1.0     # 1/s, null-space pull toward q_neutral
    # A target within these of the neutral pose is reached by moving the
    # joints straight to q_neutral (joint space: path-independent posture).
    neutral_snap: {position: 0.01, angle: 0.05}
    # After an update the commanded pose is this far from the (cleaned)
    # target: the target was clamped by what diff IK can do (counted).
    reached: {position: 0.002, angle: 0.02}
  # Commanded grasp-frame positions are clipped to this box (m); widths to
  # wsg_opening_range.
  workspace: {x: [0.20, 0.85], y: [-0.45, 0.45], z: [0.012, 0.75]}
  # A rotation block whose SVD projection moves it more than this (Frobenius)
  # counts as clipped.
  rotation_projection_tolerance: 1.0e-3
  # Monitor tolerances.
  contact_tolerance: 0.0015       # m: the brick's lowest point this close to a surface touches it
  neutral_joint_tolerance: 0.02   # rad, max over joints
  neutral_width_tolerance: 0.005  # m
  release_margin: 0.004           # m: fingers this much wider than the brick have let go
