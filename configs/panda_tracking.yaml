# eval.panda_tracking: Table II analogue on the perturbed MuJoCo Panda.
# `paper`: the Sec. 5 settings; `tuned`: ours. `settings` picks which drive adaptive_nn / ablf_nn;
# the other set is run too and reported under "other_settings".
settings: tuned
also_run_other_settings: true
controllers: [pd, pid, adaptive_nn, ablf_nn]
sim:
  t_final: 5.0
  seed: 0
  perturb: true
  mass_scale: [0.8, 1.2]
  extra_damping: [0.0, 0.5]
  frictionloss: [0.0, 0.3]
  z1_0: [0, 0, 0, 0, 0, 0, 0]
  start_on_reference_velocity: true
  disturbance_scale: 1.0
task:
  radius: 0.1
  period: 5.0
pd:   # franka_ros joint_impedance_example gains
  K: [600, 600, 600, 600, 250, 150, 50]
  D: [50, 50, 50, 20, 20, 20, 10]
pid:  # K_I = 10 K: best of the sweep K_I = κ K, κ in {2, 3, 5, 8, 10, 12, 14, 16, 18} (docs/panda.md)
  K_I: [6000, 6000, 6000, 6000, 2500, 1500, 500]
  i_max: 0.05
paper:
  ablf:
    k_i: [50, 50, 50, 50, 50, 50, 50]      # not given in Sec. 5: the 2-DOF value
    K2: [10, 10, 10, 10, 10, 10, 10]
    # k_a, k_b: only with bounds: constant; the paper's Sec. 5 values are k_a [1.2, 1.2, 1.5, 2.0, 2.0, 2.0, 1.8]
    # (printed negative; positive per docs/paper_notes.md), k_b [2.0, 2.0, 2.0, 3.0, 2.0, 2.6, 1.5]
    bounds: joint_limits
    bound_margin: 0.05
  adaptive_nn:
    k: [50, 50, 50, 50, 50, 50, 50]
    K2: [10, 10, 10, 10, 10, 10, 10]
  nn:
    layout: per_joint
    centres: corners
    variance: 1.5
    gamma: 200.0
    sigma: 0.02
    leakage: e
    normalise: true
tuned:   # ours: 4x the paper's K2, k_i <= 10 (a 1 ms delay and libfranka's filter destabilise k_i = 50), low-frequency learning (docs/panda.md, docs/sensing.md)
  # ablf.k_i and adaptive_nn.k share one linearised z1 gain per joint g (ABLF: alpha ~ qd_r - k_i k_a k_b z1 near
  # z1 = 0, with the eq. 39 bounds at home k_a k_b = [8.10712, 2.93368, 8.10712, 2.10540, 8.10712, 3.27919, 7.49042] rad^2;
  # comparator: alpha = qd_r - k z1), the same rule as the derived defaults (torch_hri.inner.defaults.z1_gain):
  # per joint the larger of the two tuned gains, g = max(10 k_a k_b, 50) (both were stable with the sensing on),
  # then ablf.k_i = g / (k_a k_b) and adaptive_nn.k = g - 1/K2 (its -z1 term adds 1 to its stiffness: 1 + K2 k =
  # K2 k_i k_a k_b, torch_hri.inner.defaults.comparator_gain). Same K2, same nn block.
  ablf:
    k_i: [10, 17.0434, 10, 23.7484, 10, 15.2477, 10]
    K2: [40, 40, 40, 40, 40, 40, 40]
    bounds: joint_limits
    bound_margin: 0.05
    # the linear gain k_i k_a k_b held at its home value along the circle (k_i constant lets joints 4 and 6 run
    # at 0.966 and 0.984 of it, eq. 39's bounds); the paper block keeps eq. 35 as printed (gain_schedule: paper)
    gain_schedule: home
    t_max: 1.0            # bounded virtual control |alpha - qd_r| <= 1 rad/s (torch_hri.inner.bounded_ablf); idle while tracking
    freeze_above: 0.5     # no adaptation while |z2| > 0.5 rad/s (saturated transients)
  adaptive_nn:
    k: [81.0462, 49.975, 81.0462, 49.975, 81.0462, 49.975, 74.8792]   # = ablf.k_i k_a k_b at home - 1/K2 (see above)
    K2: [40, 40, 40, 40, 40, 40, 40]
  nn:
    layout: per_joint
    centres: corners
    variance: 1.5
    gamma: 500.0
    sigma: 0.02
    leakage: e
    normalise: true
    adaptation: low_frequency   # W' = G (S z2 - s|z2|W - kappa (W - W_f)), W_f' = lambda (W - W_f)
    lf_gain: 0.1                # kappa
    lf_bandwidth: 20.0          # lambda [rad/s]
output:
  plots: true
  tensorboard: true
  tb_every: 10
  progress: false
sensing:   # a real Panda behind libfranka (numbers and sources: docs/sensing.md)
  enabled: true
  seed: 0
  q_resolution: 1.0e-5       # encoder step [rad] (assumed; not published)
  q_noise_std: 5.0e-6        # [rad] (assumed)
  dq_source: measured        # libfranka hands over the robot's own velocity estimate (RobotState::dq)
  dq_noise_std: 1.0e-3       # [rad/s] (assumed)
  dq_cutoff_hz: null
  f_noise_std: 0.1           # [N] per axis on the measured TCP force (assumed, as the demo's sensor)
  command_delay: true        # the torque computed at sample k acts from sample k+1
  rate_limiter: true         # libfranka limitRate
  max_torque_rate: 1000.0    # [N m/s] libfranka kMaxTorqueRate
  torque_cutoff_hz: 100.0    # libfranka kDefaultCutoffFrequency (Robot::control's low-pass)
  torque_limit: [87, 87, 87, 87, 12, 12, 12]                         # [N m] franka_ros joint_limits.yaml
  velocity_limit: [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]    # [rad/s] FCI docs, joint_limits.yaml
  velocity_guard: true
  velocity_guard_ratio: 0.9
  velocity_guard_damping: 20.0
