# PlannerPolicy settings (manip_env.policies.PlannerPolicyConfig); per-task overrides under `tasks`.
top_grasps: [xz, yz]   # grasp directions tried for boxes, in order
speed: 0.8             # trajectory speed scale in (0, 1]
settle_steps: 3        # control steps holding a target before the gripper acts
close_steps: 6         # control steps of the gripper's closing ramp
max_replans: 2         # replans after a failed grasp
lift: 0.05             # [m] retract / approach distance
min_grasp_width: 0.01  # [m] finger width below which the gripper holds nothing
slip_distance: 0.05    # [m] object centre this far from the TCP while carrying: it slipped, replan
replan_distance: 0.03  # [m] expert_action (DAgger labels) replans when the state left the plan by this much
obstacle_margin: 0.03  # [m] clearance around obstacles while moving
push_overshoot: 0.0    # [m] pushes aim this far past the goal
push_speed: 0.4        # speed scale of the straight push
push_retry_distance: 0.02  # [m] push again (up to max_replans) when the object ends farther from the goal
push_tilt: 0.5        # [rad] fingers lean back from vertical while pushing, so the palm trails the object
push_step: 0.02       # [m] ee_delta pushes lead the contact point by this much a step
push_lateral_tolerance: 0.015  # [m] ee_delta pushes start again behind the object when this far off its line
max_wait_steps: 4      # joint_delta mode: steps the plan waits for a lagging arm
pose_noise_position: 0.0  # [m] std of Gaussian noise on the perceived object pose (0: exact)
pose_noise_rotation: 0.0  # [rad]
pose_bias: [0.0, 0.0]   # [m] constant offset of the perceived object (and obstacle) x, y
perception: state     # 'depth': objects fitted to depth images of the policy's own cameras
depth_cameras: [front, side, top]  # the top view sees past a pushing hand
depth_image_size: 128  # [px]
tasks: {}             # per-task overrides, e.g. {pick_and_place_obstacle: {speed: 0.6}}
