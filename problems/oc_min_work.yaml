# Optimal control of the leg actuation (issue 12): minimum positive actuator work.
#
# f = 10 Hz (V_des = 0.25 m/s for the paper's inputs the corrections start from), with the
# true mean speed <v> held at the paper's preferred gait's ("initial": measured on the gait
# with the paper's inputs).  The stance schedules l_i(t), d_i(t) of legs 1-3 (mirrored to
# the right tripod, eq. 3) are the paper's inputs plus cubic B-spline corrections whose
# coefficients are free.  Every body-frame foot-force component stays within 25 % of its
# Table 1 peak at every node and the stability margin stays >= 0.2.  The objective is the
# positive mechanical work of the six actuators over a stride: rest-length power F dl/dt
# and hip-slider power -(F . e2) dd/dt, positive parts only (docs/design.md, Optimal
# control of the actuation).  The optimal schedules go to results/oc_min_work/optimum/.
#
#   python -m hexopt.cli solve problems/oc_min_work.yaml     # -> results/oc_min_work/
name: oc_min_work
description: "Free actuation: minimum positive actuator work, <v> of the preferred gait, forces within 25 %, margin >= 0.2, f = 10 Hz."
protocol:
  speeds: [0.25]            # V_des [m/s]
  frequency: 10.0           # Hz
analysis:
  bifurcations: false
  circling: false
actuation:
  objective: min_work
  target_speed_mps: initial # the preferred gait's <v>
  force_band: 0.25
  min_margin: 0.2
  work_smoothing_W: 1.0e-5  # smooth max(0, P) within 5e-6 W: 1e-6 W made Ipopt crawl (500 iterations)
output:
  figures: false
