"""The hardware interface of `lcdp deploy` and `lcdp sim-robot`.

Two processes talk LCM, exactly as a policy computer talks to the iiwa and Schunk WSG drivers of a
real cell (Drake's `drake-iiwa-driver` and `drake-schunk-driver`, or the manipulation course's
hardware station):

    lcdp deploy (policy computer)                    robot side (hardware, or `lcdp sim-robot`)
      CommandPublisher        ── IIWA_COMMAND ──────▶  iiwa driver (position_only)
      IiwaStatusReceiver      ◀─ IIWA_STATUS ───────   iiwa driver, 200 Hz
      CommandPublisher        ── SCHUNK_WSG_COMMAND ▶  WSG driver   (neither command after a HOLD)
      SchunkWsgStatusReceiver ◀─ SCHUNK_WSG_STATUS ─   WSG driver
      LcmImageArrayToImages   ◀─ DRAKE_RGBD_CAMERA_IMAGES_overhead / _wrist (lcmt_image_array)
      (expert / state policies, simulation only)
                              ◀─ LCDP_BRICK_STATE (lcmt_scope: brick position + 2 rotation columns)

Modules: `deploy` and `sim_robot` (the two commands), `deploy_diagram` and `sim_diagram` (their
diagrams), `deployable` (which registered tasks have a cell), `channels` (names, default URL),
`lcm_url` (checking and opening an LCM URL, and who else can reach it), `watch` (arrival times
of every channel, for startup waits and the lost-status watchdog), `safety` (the joint/gripper
command filter and its HOLD), `stop` (Ctrl-C).
Both sides build their cell from the task's scene and scenario (`lcdp.envs.TASKS`), never from a
copy of its constants.
"""
