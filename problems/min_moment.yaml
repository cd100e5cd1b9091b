# Minimum coxa-femur moments at the preferred speed (Sect. 4.3: do the legs that need the
# smallest joint moments also give a stable gait?).
#
# Protocol I inputs at V_des = 0.25 m/s, f = 10 Hz; the foot touchdown points of legs 1-3
# are free within +-3 mm of Table 1 (as in max_margin.yaml, so the two optima compare).
# The objective is the stride integral of the summed squared coxa-femur moments, with the
# joints at the documented defaults of hexopt.params.DEFAULT_JOINTS (the paper gives
# none).  The optimum is re-solved, verified and its eigenvalues recomputed from scratch.
#
#   hexopt solve problems/min_moment.yaml        # -> results/min_moment/
name: min_moment
description: "Minimum coxa-femur moment cost, feet free within +-3 mm of Table 1, V_des = 0.25 m/s, f = 10 Hz."
protocol:
  speeds: [0.25]            # V_des [m/s]
  frequency: 10.0           # Hz
  touchdown: nominal
design:
  objective: min_moment
  feet_lower_m: [[-0.014, 0.017], [0.010, 0.004], [-0.016, -0.013]]
  feet_upper_m: [[-0.008, 0.023], [0.016, 0.010], [-0.010, -0.007]]
