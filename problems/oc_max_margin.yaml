# Optimal control of the leg actuation (issue 12): maximum stability margin.
#
# V_des = 0.25 m/s, f = 10 Hz.  The stance schedules l_i(t), d_i(t) of legs 1-3 (mirrored
# to the right tripod, eq. 3) are the paper's inputs plus cubic B-spline corrections whose
# coefficients are free; the feet of legs 1-3 are free within +-3 mm of Table 1 at the same
# time.  Every body-frame foot-force component stays within 10 % of its Table 1 peak of the
# measured pattern at every node.  The objective is the stability margin 1 - spectral
# radius, written smoothly (deflated root conditions on the half-stride Jacobian).  The
# measured pattern itself deviates from Table 1 by up to ~23 % of a peak on the paper's own
# gait, so the 10 % band starts infeasible and Ipopt must first bring the forces in.  The
# half-stride modulus bound stays >= 0.1 (margins above 0.99 are not told apart).
# The optimal schedules go to results/oc_max_margin/optimum/ and are re-checked
# from those files by an independent simulation.
#
#   python -m hexopt.cli solve problems/oc_max_margin.yaml     # -> results/oc_max_margin/
name: oc_max_margin
description: "Free actuation: maximum stability margin, forces within 10 %, feet +-3 mm, V_des = 0.25 m/s, f = 10 Hz."
protocol:
  speeds: [0.25]            # V_des [m/s]
  frequency: 10.0           # Hz
analysis:
  bifurcations: false
  circling: false
actuation:
  objective: max_margin
  force_band: 0.10          # +-10 % of each component's Table 1 peak
  feet_lower_m: [[-0.014, 0.017], [0.010, 0.004], [-0.016, -0.013]]
  feet_upper_m: [[-0.008, 0.023], [0.016, 0.010], [-0.010, -0.007]]
output:
  figures: false
