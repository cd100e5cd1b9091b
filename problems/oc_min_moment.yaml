# Optimal control of the leg actuation (issue 12): minimum coxa-femur moments.
#
# V_des = 0.25 m/s, f = 10 Hz.  The stance schedules l_i(t), d_i(t) of legs 1-3 (mirrored
# to the right tripod, eq. 3) are the paper's inputs plus cubic B-spline corrections whose
# coefficients are free; the feet of legs 1-3 are free within +-3 mm of Table 1 at the same
# time.  Every body-frame foot-force component stays within 25 % of its Table 1 peak of the
# measured pattern at every node, and the stability margin stays >= 0.5.  The objective is
# the stride integral of the summed squared coxa-femur moments (joints: the documented
# defaults).  The optimal schedules go to results/oc_min_moment/optimum/ and are re-checked
# from those files by an independent simulation.
#
#   python -m hexopt.cli solve problems/oc_min_moment.yaml     # -> results/oc_min_moment/
name: oc_min_moment
description: "Free actuation: minimum coxa-femur moment cost, forces within 25 %, margin >= 0.5, feet +-3 mm, V_des = 0.25 m/s, f = 10 Hz."
protocol:
  speeds: [0.25]            # V_des [m/s]
  frequency: 10.0           # Hz
analysis:
  bifurcations: false
  circling: false
actuation:
  objective: min_moment
  force_band: 0.25          # +-25 % of each component's Table 1 peak
  min_margin: 0.5           # 1 - spectral radius
  feet_lower_m: [[-0.014, 0.017], [0.010, 0.004], [-0.016, -0.013]]
  feet_upper_m: [[-0.008, 0.023], [0.016, 0.010], [-0.010, -0.007]]
output:
  figures: false
