# A 2-parameter stability map like Fig. 14, for any pair of layout parameters: here the
# leg stiffness k against the hind foot's fore-aft position b3_e2, on a 21 x 21 grid at
# V_des 0.25 m/s, f 10 Hz.  Another pair: --set 'parameters={V_des: {lower: 0.15, upper: 0.4}, f_hz: {lower: 6, upper: 16}}'
#   hexopt scan problems/scan_map.yaml --workers 2
name: scan_map
description: Margin over (k, b3_e2), +-40 % of Table 1
nominal: {V_des_mps: 0.25, f_hz: 10.0}
parameters:
  k_N_per_m: {plus_minus_percent: 40}
  b3_e2: {plus_minus_percent: 40}
sampler: {method: grid, points_per_axis: 21}
