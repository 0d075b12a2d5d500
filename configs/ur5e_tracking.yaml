# eval.tracking on our UR5e (assets/ur5e.xml; numbers and sources: docs/ur5e_facts.md):
#   torch-hri tracking --robot assets/ur5e.xml --config configs/ur5e_tracking.yaml --out runs/tracking_ur5e
# The sections and keys of configs/panda_tracking.yaml; every per-joint value is null, i.e. derived from
# the arm's model (torch_hri.inner.defaults; sensing limits from the file). The home pose is the file's
# `home` keyframe. This is exactly what eval.tracking uses without --config (docs/robots.md).
settings: tuned
also_run_other_settings: true
ablations: true
controllers:
- pd
- pid
- adaptive_nn
- ablf_nn
sim:
  perturb: true
  seed: 0
  mass_scale:
  - 0.8
  - 1.2
  extra_damping:
  - 0.0
  - 0.5
  frictionloss:
  - 0.0
  - 0.3
  t_final: 5.0
  z1_0: null
  start_on_reference_velocity: true
  disturbance_scale: 1.0
task:
  radius: null  # sized from the model (torch_hri.tasks.placement)
  period: 5.0
  fd_step: 0.001
pd:
  K: null
  D: null
pid:
  K_I: null
  i_max: 0.05
paper:
  ablf:
    k_i: null
    K2: null
    bounds: joint_limits
    bound_margin: 0.05
    t_max: null
    freeze_above: null
    pinv: damped
    eps: 0.001
  adaptive_nn:
    k: null
    K2: null
  nn:
    layout: per_joint
    centres: corners
    grid_points: 3
    variance: 1.5
    gamma: 200.0
    sigma: 0.02
    leakage: e
    normalise: true
    scale_floor:
    - 0.05
    - 0.1
    - 0.1
    - 0.5
    adaptation: standard
    lf_gain: 1.0
    lf_bandwidth: 2.0
tuned:
  ablf:
    k_i: null
    K2: null
    bounds: joint_limits
    bound_margin: 0.05
    t_max: null         # unbounded like its comparator (the robot-agnostic default, torch_hri.experiments.arm_tracking)
    freeze_above: null
    pinv: damped
    eps: 0.001
    gain_schedule: home # the linear gain k_i k_a k_b held at its home value (the comparator's), as the Panda's
  adaptive_nn:
    k: null
    K2: null
  nn:
    layout: per_joint
    centres: corners
    grid_points: 3
    variance: 1.5
    gamma: 500.0
    sigma: 0.02
    leakage: e
    normalise: true
    scale_floor:
    - 0.05
    - 0.1
    - 0.1
    - 0.5
    adaptation: low_frequency
    lf_gain: 0.1
    lf_bandwidth: 20.0
sensing:
  enabled: true
  seed: 0
  q_resolution: 1.0e-05
  q_noise_std: 5.0e-06
  dq_source: measured
  dq_noise_std: 0.001
  dq_cutoff_hz: null
  f_noise_std: 0.1
  command_delay: true
  rate_limiter: true
  max_torque_rate: 1000.0
  torque_cutoff_hz: 100.0
  torque_limit: null
  velocity_limit: null
  velocity_guard: true
  velocity_guard_ratio: 0.9
  velocity_guard_damping: 20.0
output:
  plots: true
  tensorboard: true
  progress: false
  tb_every: 10
