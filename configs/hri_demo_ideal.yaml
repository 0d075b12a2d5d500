# python -m eval.hri_demo --config configs/hri_demo_ideal.yaml --out DIR: the double loop of Fig. 1 on an idealised
# Panda: exact q and q̇, an ideal actuator, a wrist force sensor with 0.1 N of white noise, Sec. 4.2's exploration
# and a 10 s collect. This was the main job before the default became the paper's experiment (configs/hri_demo.yaml);
# it holds exactly the dataclass defaults of torch_hri.hri.double_loop.HRIDemoConfig (a test keeps them equal).
seed: 0
phases:            # Fig. 16: collect | learn | apply, in seconds (multiples of `segment`)
  collect: 10.0
  learn: 6.0
  apply: 14.0
  segment: 2.0     # one episode: new human target s1(0) and environment position s2(0)
  replay: 0.0      # s of held-out episodes replayed after the run under the initial, learned and optimal laws (0: off; docs/hri_demo.md)
outer:             # per Cartesian axis, batched over x, y, z
  h: 0.01          # outer sample time (Sec. 5: 10 ms); u is held over 10 inner steps
  N: 4
  discount_rate: 0.5   # beta [1/s], gamma = exp(-beta h) = 0.995 (docs/paper_notes.md §1.9); null: give outer.gamma, the per-sample discount
  method: indirect     # identify the window model by IV, then its DARE (robust to the sensor noise; vi, pi: Bellman regression)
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
  explore_scale: 1.0   # N, e_k = sum_{w=1..10} (scale/w) sin(k w)
  s1_scale: 0.1
  s2_scale: 0.05
admittance:        # eq. 5: M_d xdd_r + C_d xd_r + u = F
  mass: [5.0, 5.0, 5.0]
  damping: [30.0, 30.0, 30.0]
environment:       # unknown to the controller; M_e = 0 is the paper's eq. 7 environment
  M_e: [0.0, 0.0, 0.0]
  C_e: [10.0, 10.0, 10.0]
  G_e: [100.0, 100.0, 100.0]
human:             # unknown spring-damper toward the human's intended x_d = G1 s1
  stiffness: 200.0
  damping: 20.0
  noise_std: 0.1      # N, white noise on the measured force: the order of a wrist F/T sensor's noise
  max_force: 40.0
inner:             # ABLF + per-joint RBFNN (eq. 46), eq. 39 bounds inside the joint limits
  k_i: [50, 50, 50, 50, 50, 50, 50]
  K2: [100, 100, 100, 100, 60, 60, 60]   # Sec. 5 prints 10 (too soft here, docs/hri_demo.md)
  bound_margin: 0.05
  pinv: damped
  eps: 1.0e-3
  nn_variance: 1.5
  nn_gamma: 200.0
  nn_sigma: 0.02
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
  enabled: false     # configs/hri_demo.yaml turns it on, with every sensing key (a key given beside
                     # `enabled: false` would be ignored, so it is an error)
output:
  tensorboard: true
  plots: true
  progress: true
  tb_every: 20
  log_every: 10
  render_fps: 25
  render_width: 480
  render_height: 360
