# The double-loop demo on our UR5e (assets/ur5e.xml):
#   torch-hri demo --robot assets/ur5e.xml --config configs/hri_demo_ur5e.yaml --out runs/demo_ur5e
# The same sections and keys as configs/hri_demo_ideal.yaml (the idealised demo); the inner loop's per-joint gains are null,
# i.e. derived from the arm's model (torch_hri.inner.defaults). No per-joint number is UR5e-specific.
# python -m eval.hri_demo --out DIR: the double loop of Fig. 1 on the simulated Panda.
# Every key is a field of torch_hri.hri.double_loop.HRIDemoConfig; override with --set key=value.
seed: 0
phases:            # Fig. 16: collect | learn | apply, in seconds (multiples of `segment`)
  collect: 10.0
  learn: 6.0
  apply: 14.0
  segment: 2.0     # one episode: new human target s1(0) and environment position s2(0)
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
  k_i: null   # derived from the model (torch_hri.inner.defaults)
  K2: null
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
output:
  tensorboard: true
  plots: true
  progress: true
  tb_every: 20
  log_every: 10
  render_fps: 25
  render_width: 480
  render_height: 360
