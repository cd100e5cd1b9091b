# The fold of the upright-posture straight branch (Sect. 4.1 variant), by pseudo-arclength.
#
# Traced down from V_des = 0.25 m/s at 10 Hz, the straight branch of problems/upright.yaml
# turns back at a fold just below 0.10 m/s (V_des = 0.09997 m/s, mean speed 0.060 m/s,
# half-map multiplier +1) and returns upwards as a second, unstable straight gait
# (spectral radius 1.0 at the fold to about 2.3 at 0.54 m/s): between the fold and the top
# of the range every speed has two straight gaits.  Natural-parameter continuation sees
# only the stable sheet and would stop at the fold.  Above about 0.55 m/s the unstable
# sheet fails the 1e-6 return check with 40 intervals (RK4 error), hence the range.
#
#   hexopt solve problems/upright_fold.yaml    # -> results/upright_fold/
name: upright_fold
description: "Upright posture at 10 Hz: the fold of the straight branch near 0.10 m/s, both sheets (pseudo-arclength)."
model:
  posture: upright                             # Params.upright(): sin 2 Omega t fore-aft forces
protocol:
  speeds: {start: 0.05, stop: 0.50, num: 46}   # V_des [m/s], 0.01 m/s steps
  frequency: {protocol: 1}                     # f = 10 Hz
  touchdown: nominal
analysis:
  continuation: arclength                      # follow the branch through its fold
