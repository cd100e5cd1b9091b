# The upright-posture variant of Seipel, Holmes & Full (2004), Sect. 4.1 (Fig. 13).
#
# Front and hind legs take the middle leg's decelerate-then-accelerate fore-aft force
# pattern (sin 2 Omega t) at one third of its peak magnitude; lateral forces are unchanged.
# Run at protocol I's constant 10 Hz over V_des = 0.10 to 0.60 m/s (0.02 m/s steps), to
# compare with problems/protocol1.yaml: the paper finds this pattern can destabilise.
#
#   hexopt solve problems/upright.yaml    # -> results/upright/
name: upright
description: "Upright-posture fore-aft forces (Sect. 4.1), protocol I frequency."
model:
  posture: upright                             # Params.upright(): sin 2 Omega t fore-aft forces
protocol:
  speeds: {start: 0.10, stop: 0.60, num: 26}   # V_des [m/s]
  frequency: {protocol: 1}                     # f = 10 Hz
  touchdown: nominal
