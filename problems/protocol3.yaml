# Speed protocol III of Seipel, Holmes & Full (2004), Sect. 3.2:
#   the frequency line up to 0.35 m/s, then 13 Hz; nominal feet. Column III of Fig. 11.
#
# Gaits over the insect's speed range, V_des = 0.10 to 0.60 m/s in 0.01 m/s steps, with
# eigenvalues and bifurcations along the branch.
#
#   hexopt solve problems/protocol3.yaml --workers 4    # -> results/protocol3/
name: protocol3
description: "Speed protocol III (Sect. 3.2, Fig. 11 column III)."
protocol:
  speeds: {start: 0.10, stop: 0.60, num: 51}   # V_des [m/s]
  frequency: {protocol: 3}                     # f(V_des) of protocol III [Hz]
  touchdown: nominal                           # Table 1 feet at every speed
