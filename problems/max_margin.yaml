# Maximum stability margin at the preferred speed (Sect. 4.3 question: what do the most
# stable legs cost in joint moments?).
#
# Protocol I inputs at V_des = 0.25 m/s, f = 10 Hz; the foot touchdown points of legs 1-3
# are free within +-3 mm of Table 1 (right tripod mirrored).  +-3 mm is about a tenth of
# a leg length of a 3 g cockroach: a change of posture the animal could make without a
# different gait, and small enough that the hind leg still lifts off first.  The objective
# is the margin 1 - max|lambda| of the three nontrivial Poincare eigenvalues, written
# smoothly inside the gait NLP (Jury conditions on the half-stride Jacobian).  The optimum
# is re-solved and verified from scratch.
#
#   hexopt solve problems/max_margin.yaml        # -> results/max_margin/
name: max_margin
description: "Maximum stability margin, feet free within +-3 mm of Table 1, V_des = 0.25 m/s, f = 10 Hz."
protocol:
  speeds: [0.25]            # V_des [m/s]
  frequency: 10.0           # Hz
  touchdown: nominal        # the starting feet (Table 1)
design:
  objective: max_margin
  feet_lower_m: [[-0.014, 0.017], [0.010, 0.004], [-0.016, -0.013]]
  feet_upper_m: [[-0.008, 0.023], [0.016, 0.010], [-0.010, -0.007]]
