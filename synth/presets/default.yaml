# The default generator configuration: every key, with its default. Other presets override parts of it.
# synth/config.py documents each key; .notes/synth.md explains the label rules.
suite: default
renderer: tiny            # tiny = ER_TINY_RENDERER (CPU, headless); egl = hardware OpenGL through EGL
image: {width: 640, height: 480}
camera:
  model: kinect_v2        # kinect_v1 | kinect_v2 | realsense_d435
  tilt_deg: [0.0, 25.0]
  yaw_deg: [0.0, 360.0]
  frame_fill: [0.75, 0.95]
  look_at_jitter_m: 0.03
  near_m: 0.05
  far_m: 6.0
lighting:
  level: normal
  lumens: [800.0, 1200.0]
  reference_lumens: 1000.0
  ambient: 0.45
  diffuse: 0.55
  specular: 0.12
  elevation_deg: [35.0, 85.0]
  color_jitter: 0.08
  shadows: true
parcels:
  count: [6, 14]
  categories: {box: 0.55, pouch: 0.2, envelope: 0.12, bubble_mailer: 0.13}
  size_jitter: 0.1
  texture_px: 128
layout:
  shares: {bin: 0.4, pile: 0.35, pallet: 0.25}
  drop_height_m: [0.05, 0.12]
physics:
  timestep_s: 0.004166666666666667
  solver_iterations: 20
  max_settle_steps: 1500
  drop_interval_steps: 150
  check_every: 20
  rest_linear_mps: 0.01
  rest_angular_rps: 0.15
  rest_checks: 2
  explode_speed_mps: 4.0
  penetration_tol_m: 0.006
  workspace_margin_m: 0.05
  max_attempts: 12
  support_friction: 0.6
  spinning_friction: 0.002
  rolling_friction: 0.0005
  linear_damping: 0.04
  angular_damping: 0.04
sensor:                   # one model per camera model (docs/synth.md, "Depth")
  enabled: true
  edge_threshold_m: 0.02
  flying_pixel_prob: 0.35
  edge_dropout_prob: 0.25
  dark_threshold: 0.12
  dark_dropout_prob: 0.7
  grazing_deg: 78.0
  rgb_noise_std: 2.0
  kinect_v1:              # structured light: Nguyen et al. 2012, Khoshelham & Elberink 2012
    axial_a_m: 0.0012
    axial_b_m: 0.0019
    axial_z0_m: 0.4
    axial_c_m: 0.0001
    quantization: disparity
    focal_baseline_px_m: 43.5
    disparity_step_px: 0.125
    min_range_m: 0.4
    max_range_m: 4.5
  kinect_v2:              # time of flight: Fankhauser et al. 2015, Sarbolandi et al. 2015
    axial_a_m: 0.0015
    axial_b_m: -0.0005
    axial_c_m: 0.0003
    axial_d_m: 0.0001
    multipath_gain: 0.1
    multipath_radius_m: 0.05
    multipath_max_m: 0.01
    min_range_m: 0.5
    max_range_m: 4.5
  realsense_d435:         # active stereo: Intel D400 tuning guide
    baseline_m: 0.05
    subpixel_px: 0.08
    projector_offset_m: 0.025
    min_range_m: 0.2
    max_range_m: 10.0
labels:
  cup_diameter_m: 0.03
  min_occlusion_degree: 0.5
  max_face_tilt_deg: 60.0
  picking_rect_scale: 0.5
pick:
  enabled: true
  lift_height_m: 0.08
  lift_steps: 48
  hold_steps: 24
  resettle_steps: 24
  solver_iterations: 15   # in the lift trials' world only (20 settle the scene)
  max_force_n: 300.0
  max_translation_mm: 10.0
  max_rotation_deg: 10.0
  pick_order: true
  max_order_trials: 40
occlusion:
  target_degree: null
  targets: 2
splits: {train: 0.8, val: 0.1, test: 0.1}
