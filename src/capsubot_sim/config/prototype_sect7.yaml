# capsubot model file: SI units (capsubot --model FILE, node parameter model_file)
description: 'the best plausible model of the paper''s prototype (sect. 7) found by scripts/fit_prototype.py: stops and force gradient'
model:
  M:                    0.193                  # mass of the housing with the solenoid (kg), Table 1; in (0, inf) kg
  m:                    0.074                  # mass of the core (kg), Table 1; in (0, inf) kg
  c:                    256.23                 # spring rate (N/m), Table 1; in (0, inf) N/m
  F0:                   1.5999999999999983     # solenoid force at the nominal current, xi = 0 (N), Table 1; in [0, inf) N
  mu:                   0.3328119136168164     # dry friction coefficient of the housing on the ground (-), Table 1; in [0, inf)
  g:                    9.81                   # gravitational acceleration (m/s^2); in (0, inf) m/s^2
  nominal_voltage:      12.0                   # supply voltage that gives the nominal current, i.e. force F0 (V); in (0, inf) V
  coil_time_constant:   0.0029811033457698938  # L/R of the coil (s) at xi = 0; 0: the current follows the voltage at once (ideal); in [0, inf) s
  force_exponent:       1.0                    # n of Fe ~ |i|^n (-); 1: force proportional to the current (ideal); in (0, inf)
  force_gradient:       12.42101266333351      # relative change of the force per metre of core travel xi (1/m); 0: ideal; in (-inf, inf) 1/m
  stop_backward:        0.008400342912382452   # distance from xi = 0 to the end stop behind the core, at xi = -stop_backward (m); 0: none; in [0, 1] m
  stop_forward:         0.009877442324837062   # distance from xi = 0 to the end stop ahead of the core, at xi = +stop_forward (m); 0: none; in [0, 1] m
  restitution:          0.18643026297572662    # coefficient of restitution of the core at an end stop (-), 0 plastic .. 1 elastic; in [0, 1]
  air_gap:              0.0                    # magnetic air gap at xi = 0 (m), force ~ (air_gap / (air_gap - xi))^2; 0: no gap law; in [0, 1] m
  inductance_gap_share: 0.0                    # share of the coil inductance at xi = 0 that the air gap sets (-), back-EMF; 0: none; in [0, 1)
identification:
  verdict: not_explained
  quality: 'chi2/dof = 35.8 with the stated uncertainties (p = 2.6e-159): the residuals are far larger
    than the measurements scatter'
  fitted: [mu, F0, coil_time_constant, stop_backward, stop_forward, restitution, force_gradient]
  fixed: {M: 0.193, m: 0.074, c: 256.23, g: 9.81, nominal_voltage: 12.0, force_exponent: 1.0, air_gap: 0.0,
    inductance_gap_share: 0.0}
  not_identifiable: {}
  values: {mu: 0.3328119136168164, F0: 1.5999999999999983, coil_time_constant: 0.0029811033457698938,
    stop_backward: 0.008400342912382452, stop_forward: 0.009877442324837062, restitution: 0.18643026297572662,
    force_gradient: 12.42101266333351}
  ci95:
    mu: [0.2871439485720486, 0.3857430058899361]
    F0: [1.3738218612325988, 1.6]
    coil_time_constant: [0.001350769421896031, 0.006579196281839201]
    stop_backward: [0.0005000000000000001, 0.014999999999999998]
    stop_forward: [0.008197453876040536, 0.011901728067740841]
    restitution: [0.10222822235622103, 0.31560566968047066]
    force_gradient: [-5.717432102581325, 30.559457429248347]
  correlations:
    mu: {mu: 1.0000000000000002, F0: 0.7813336268459004, coil_time_constant: -0.08680797822857328, stop_backward: -0.013798453748184643,
      stop_forward: 0.4286076622456213, restitution: -0.441635358859269, force_gradient: -0.5733210828524936}
    F0: {mu: 0.7813336268459004, F0: 0.9999999999999999, coil_time_constant: 0.4519712233153999, stop_backward: 0.1749147963314669,
      stop_forward: 0.8219050856879878, restitution: 0.08874230554663848, force_gradient: -0.1880102632950254}
    coil_time_constant: {mu: -0.08680797822857325, F0: 0.4519712233153999, coil_time_constant: 1.0, stop_backward: 0.26402447559627334,
      stop_forward: 0.600341166534208, restitution: 0.7106680109218373, force_gradient: 0.5221127112956132}
    stop_backward: {mu: -0.013798453748184631, F0: 0.1749147963314669, coil_time_constant: 0.26402447559627334,
      stop_backward: 1.0000000000000002, stop_forward: 0.39051511780691067, restitution: 0.4060712585733496,
      force_gradient: 0.22540985963782031}
    stop_forward: {mu: 0.4286076622456213, F0: 0.8219050856879878, coil_time_constant: 0.600341166534208,
      stop_backward: 0.39051511780691067, stop_forward: 0.9999999999999998, restitution: 0.517556561311699,
      force_gradient: 0.31094703453478856}
    restitution: {mu: -0.44163535885926897, F0: 0.08874230554663845, coil_time_constant: 0.7106680109218373,
      stop_backward: 0.4060712585733496, stop_forward: 0.517556561311699, restitution: 1.0000000000000002,
      force_gradient: 0.8944827641745375}
    force_gradient: {mu: -0.5733210828524936, F0: -0.18801026329502538, coil_time_constant: 0.5221127112956132,
      stop_backward: 0.22540985963782037, stop_forward: 0.3109470345347885, restitution: 0.894482764174538,
      force_gradient: 1.0}
  residual_rms_mps: 0.005356154241309484
  chi2_reduced: 35.83515086127627
  points: 30
  weighted: true
  evaluations: 562
  sources: [sect. 7 points]
  start: {M: 0.193, m: 0.074, c: 256.23, F0: 1.25, mu: 0.29, g: 9.81, nominal_voltage: 12.0, coil_time_constant: 0.003,
    force_exponent: 1.0, force_gradient: 0.0, stop_backward: 0.005, stop_forward: 0.005, restitution: 0.5,
    air_gap: 0.0, inductance_gap_share: 0.0}
