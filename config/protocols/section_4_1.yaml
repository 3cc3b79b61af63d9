# Ma et al. 2023, section 4.1: displacement against external force (Fig. 10).
# 20 mm fingertips of E = 1 MPa, grasped at 30 N; F1 from 0 to 10 N in 1 N steps.
protocol: section_4_1
title: "4.1: varying external force (D = 20 mm, E = 1 MPa, grasp 30 N)"
configurations:
  - name: d20_e1_g30
    fingertip: {diameter: 0.020, youngs_modulus: 1.0e6}
    grasp_force: 30.0       # N
steady:                     # the grasp has settled when it holds within +-tolerance for time
  tolerance: 0.3            # N
  time: 1.0                 # s
  timeout: 15.0             # s: give up (and release) if it never settles
external_force:             # F1 steps: from, to, step (N); each held for hold s, of which the
  from: 0.0                 # last record s are averaged
  to: 10.0
  step: 1.0
  hold: 1.5                 # s
  record: 0.5               # s
