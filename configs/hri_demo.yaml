# python -m eval.hri_demo --out DIR: the double loop of Fig. 1 on the simulated Panda, as the paper ran it: the
# force the outer loop learns from is the Panda's own estimate from its joint-torque sensors (no wrist sensor),
# the controller sees quantised, noisy q and q̇, and its torque goes through libfranka's command path.
# Every key is a field of torch_hri.hri.double_loop.HRIDemoConfig; override with --set key=value.
seed: 0
phases:            # Fig. 16: collect | learn | apply, in seconds (multiples of `segment`)
  collect: 30.0    # the longest a person is asked to be shaken (at most 30 s)
  learn: 6.0
  apply: 14.0
  segment: 2.0     # one episode: new human target s1(0) and environment position s2(0)
  replay: 6.0      # s of held-out episodes replayed after the run under the initial, learned and optimal laws (docs/hri_demo.md)
outer:             # per Cartesian axis, batched over x, y, z
  h: 0.01          # outer sample time (Sec. 5: 10 ms); u is held over 10 inner steps
  N: 4
  discount_rate: 0.5   # beta [1/s], gamma = exp(-beta h) = 0.995 (docs/paper_notes.md §1.9); null: give outer.gamma, the per-sample discount
  method: indirect     # identify the window model by IV, then its DARE (robust to the sensor noise; vi, pi: Bellman regression)
  intercept: global    # y_k = A_w z + c: the constant c absorbs the force estimate's offset (docs/outer_loop.md)
  tol: 1.0e-3
  max_iter: 3000
  norm: fro
  P0: 0.01
  subspace_rank: 8     # fit on the estimated consistent-window subspace (docs/paper_notes.md §1.10); null: raw windows
  Q1: 100.0            # SI units: Q2/R ~ (100 N/m)^2 (the paper's 1, 0.3, 0.1 give no interaction)
  Q2: 10000.0
  R: 1.0
  F1: -1.0
  G1: 0.3
  F2: -1.0
  G2: 1.0
  output: reference    # y = [xdot_r, x_r, s1] (admittance state) or `measured` (TCP from the encoders)
  exploration: multisine      # per-axis sines in the band where the 4-state model holds (`paper`: Sec. 4.2's 11-48 Hz series)
  explore_band_hz: [0.2, 3.0]
  explore_components: 10
  explore_scale: 1.8   # N rms per axis (a person feels it: at most 2 N)
  s1_scale: 0.1
  s2_scale: 0.05
admittance:        # eq. 5: M_d xdd_r + C_d xd_r + u = F
  mass: [5.0, 5.0, 5.0]
  damping: [30.0, 30.0, 30.0]
environment:       # unknown to the controller; M_e = 0 is the paper's eq. 7 environment
  M_e: [0.0, 0.0, 0.0]
  C_e: [10.0, 10.0, 10.0]
  G_e: [100.0, 100.0, 100.0]
human:             # unknown spring-damper toward the human's intended x_d = G1 s1 (no noise_std: the force error
  stiffness: 200.0 # comes from the joint-torque estimate, sensing below)
  damping: 20.0
  max_force: 40.0
inner:             # ABLF + per-joint RBFNN (eq. 46), eq. 39 bounds inside the joint limits
  k_i: null         # derived from the model and the command path's lag (torch_hri.inner.defaults); 50 diverges here
  K2: null
  bound_margin: 0.05
  pinv: damped
  eps: 1.0e-3
  nn_variance: 1.5
  nn_gamma: 200.0
  nn_sigma: 0.1        # e-modification leakage; 0.02 lets the weights drift until the null space goes unstable in a 30 s collect
  nn_leakage: e
  nn_scale: [0.3, 0.5, 0.5, 3.0]
  feedforward: nominal   # adds M̂(q) q̈_r from the nominal model (as libfranka exposes it; not eq. 46; `none` = pure eq. 46; see docs/hri_demo.md)
ik:
  kp: 900.0
  kd: 60.0
  posture_gain: 25.0
  posture_damping: 10.0
  damping: 1.0e-3
plant:             # the controller's model is the nominal Panda; the plant is perturbed
  perturb: true
  seed: 0
  mass_scale: [0.8, 1.2]
  extra_damping: [0.0, 0.5]
  frictionloss: [0.0, 0.3]
sensing:           # the controller's sensors and command path (docs/sensing.md); off: exact q, qd and an ideal actuator
  enabled: true
  seed: 0
  q_resolution: 1.0e-5     # rad, encoder step
  q_noise_std: 5.0e-6      # rad
  dq_source: measured      # the robot's velocity estimate + noise (or `difference`)
  dq_noise_std: 1.0e-3     # rad/s
  dq_cutoff_hz: null
  force_source: joint_torque_estimate   # the Panda's own estimate (docs/sensing.md); wrist_ft: configs/hri_demo_sensing.yaml
  tau_noise_std: 0.005     # N·m, torque-sensor noise (Panda datasheet)
  tau_resolution: 0.02     # N·m, torque-sensor step (Panda datasheet)
  tcp_offset: [1.4, -0.4, 1.7]   # N, the no-contact reading at home (franka_ros report); sets the sensor offsets
  observer_gain: 100.0     # 1/s, momentum observer
  force_cutoff_hz: 30.0    # Hz, low-pass of the TCP estimate
  force_pinv_damping: 1.0e-3
  command_delay: true      # the torque of sample k acts from k+1
  rate_limiter: true       # libfranka limitRate, 1000 N m/s
  max_torque_rate: 1000.0
  torque_cutoff_hz: 100.0  # libfranka's command low-pass
  torque_limit: null       # null: the Panda's
  velocity_limit: null     # null: the Panda's
  velocity_guard: true
  velocity_guard_ratio: 0.9
  velocity_guard_damping: 20.0
identification:    # before the run, nothing touching: the links' parameters fitted to the joint-torque sensors (docs/sensing.md)
  enabled: true    # the identified model is the controller's nominal model, and the estimate subtracts it
  duration: 20.0   # s of joint multisine around home (1 s fade in and out)
  amplitude: 0.15  # rad, peak per joint
  band_hz: [0.1, 1.0]
  components: 4    # sines per joint, each joint on its own frequencies
  prior_std: 0.3   # relative std of the prior around the file's parameters
  cutoff_hz: 10.0  # Hz, zero-phase low-pass before q̈ is formed
  seed_offset: 7919
output:
  tensorboard: true
  plots: true
  progress: true
  tb_every: 20
  log_every: 10
  render_fps: 25
  render_width: 480
  render_height: 360
