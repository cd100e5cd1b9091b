# Basin of attraction and exact sensitivities of the preferred gait (V_des = 0.25 m/s,
# f = 10 Hz): extents along v [m/s], delta [rad], omega [rad/s] (both signs, back within
# 1e-3 in at most 100 strides), two 2-D slices with the kicks of Figs. 9-10 marked, and the
# derivatives of the margin, <v>, stride period, fixed point and eigenvalue moduli by every
# parameter (sensitivity.png ranks the margin's elasticities).
#
#   hexopt solve problems/basin_preferred.yaml       # -> results/basin_preferred/
name: basin_preferred
description: "Basin of attraction and sensitivities of the preferred gait."
protocol:
  speeds: [0.25]
  frequency: 10
analysis:
  bifurcations: false
  circling: false
  sensitivity: true
  basin:
    strides: 100
    tolerance: 1.0e-3
    max_kick_v_mps: 0.5
    max_kick_delta_rad: 3.0
    max_kick_omega_radps: 60.0
    grid: 21
    slices: [{x: delta, y: omega}, {x: v, y: delta}]
