# Basins of attraction along speed protocol I (f = 10 Hz, Table 1 feet): the largest kick of
# each touchdown coordinate (v [m/s], delta [rad], omega [rad/s]), each sign, from which the
# straight gait is back within 1e-3 in at most 100 strides (docs/design.md, "Basins of
# attraction"), at stable speeds on both sides of the pitchforks at 0.117 and 0.207 m/s and
# up to the Neimark-Sacker point near 0.59 m/s.  The branch is continued over the whole
# range; only the listed speeds are kicked.
#
#   hexopt solve problems/basins_protocol1.yaml      # -> results/basins_protocol1/
#   hexopt reproduce --only basins                   # also writes results/basins.md
name: basins_protocol1
description: "Basins of attraction of the straight gait along protocol I."
protocol:
  speeds: {start: 0.10, stop: 0.60, num: 51}   # V_des [m/s]
  frequency: {protocol: 1}                     # 10 Hz
analysis:
  bifurcations: false
  circling: false
  sensitivity: false
  basin:
    strides: 100              # N
    tolerance: 1.0e-3         # scaled max-norm (v / v*, delta / 1 rad, omega / 1 rad/s)
    max_kick_v_mps: 0.5
    max_kick_delta_rad: 3.0
    max_kick_omega_radps: 60.0
    bisection_steps: 24
    slices: []
    speeds_mps: [0.10, 0.11, 0.21, 0.22, 0.25, 0.30, 0.35, 0.40, 0.45, 0.50, 0.55, 0.58]
output:
  figures: false
