# Ma et al. 2023, section 4.2: varying contact area (Fig. 12): fingertips of 20 and 30 mm,
# E = 1 MPa, grasped at 30 N (the section's setup; the paper does not restate the force).
protocol: section_4_2
title: "4.2: varying contact area (D = 20 and 30 mm, E = 1 MPa, grasp 30 N)"
configurations:
  - name: d20_e1_g30
    fingertip: {diameter: 0.020, youngs_modulus: 1.0e6}
    grasp_force: 30.0
  - name: d30_e1_g30
    fingertip: {diameter: 0.030, youngs_modulus: 1.0e6}
    grasp_force: 30.0
steady: {tolerance: 0.3, time: 1.0, timeout: 15.0}
external_force: {from: 0.0, to: 10.0, step: 1.0, hold: 1.5, record: 0.5}
