# Ma et al. 2023, section 4.4: varying grasp force (Fig. 15): 20, 30 and 40 N. The paper does not
# name the fingertip for this section; 4.1's (D = 20 mm, E = 1 MPa) is assumed. At 40 N its
# indentation passes a third of the 10 mm thickness (the estimator's diagnostics say so).
protocol: section_4_4
title: "4.4: varying grasp force (20, 30 and 40 N; D = 20 mm, E = 1 MPa assumed)"
configurations:
  - name: d20_e1_g20
    fingertip: {diameter: 0.020, youngs_modulus: 1.0e6}
    grasp_force: 20.0
  - name: d20_e1_g30
    fingertip: {diameter: 0.020, youngs_modulus: 1.0e6}
    grasp_force: 30.0
  - name: d20_e1_g40
    fingertip: {diameter: 0.020, youngs_modulus: 1.0e6}
    grasp_force: 40.0
steady: {tolerance: 0.3, time: 1.0, timeout: 15.0}
external_force: {from: 0.0, to: 10.0, step: 1.0, hold: 1.5, record: 0.5}
