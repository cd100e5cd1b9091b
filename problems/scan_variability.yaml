# Animal variability (issue 15): m, I, k and the six foot coordinates of the left tripod
# (mirrored to the right) each within +-20 % of Table 1, at V_des 0.25 m/s and f 10 Hz.
# The samples are Saltelli's design for Sobol' indices: N = 512 base points of a scrambled
# Sobol' sequence give N (d + 2) = 512 x 11 = 5632 animals (every row is uniform on the box),
# >= the 4096 of the issue.  hexopt scan problems/scan_variability.yaml --workers 2
name: scan_variability
description: Stable fraction and Sobol' indices of margin and <v> over +-20 % animal variability
nominal: {V_des_mps: 0.25, f_hz: 10.0}
parameters:
  m_kg: {plus_minus_percent: 20}
  I_kg_m2: {plus_minus_percent: 20}
  k_N_per_m: {plus_minus_percent: 20}
  b1_e1: {plus_minus_percent: 20}
  b1_e2: {plus_minus_percent: 20}
  b2_e1: {plus_minus_percent: 20}
  b2_e2: {plus_minus_percent: 20}
  b3_e1: {plus_minus_percent: 20}
  b3_e2: {plus_minus_percent: 20}
sampler: {method: sobol, n: 512, seed: 2004}
indices: {sobol: true, outputs: [margin, mean_speed, stable]}
figures: {map: [b1_e1, b1_e2]}   # the two that matter most for the margin
