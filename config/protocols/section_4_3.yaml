# Ma et al. 2023, section 4.3: varying elastic modulus (Fig. 14): 30 mm fingertips of E = 1 and
# 0.3 MPa, grasped at 30 N.
protocol: section_4_3
title: "4.3: varying elastic modulus (D = 30 mm, E = 1 and 0.3 MPa, grasp 30 N)"
# The 30 mm fingertips are hemispheres, 15 mm thick. At E = 0.3 MPa and 30 N Hertz gives about
# 13 mm of indentation per contact: far past Hertz's range (the model flags it), and the reason
# motor 1's travel in rig.yaml reaches 35 mm.
configurations:
  - name: d30_e1_g30
    fingertip: {diameter: 0.030, youngs_modulus: 1.0e6, thickness: 0.015}
    grasp_force: 30.0
  - name: d30_e03_g30
    fingertip: {diameter: 0.030, youngs_modulus: 0.3e6, thickness: 0.015}
    grasp_force: 30.0
steady: {tolerance: 0.3, time: 1.0, timeout: 15.0}
external_force: {from: 0.0, to: 10.0, step: 1.0, hold: 1.5, record: 0.5}
