# Speed protocol I of Seipel, Holmes & Full (2004), Sect. 3.2:
#   constant frequency f = 10 Hz, nominal (Table 1) feet. Column I of Fig. 11.
#
# Gaits over the insect's speed range, V_des = 0.10 to 0.60 m/s in 0.01 m/s steps, with
# eigenvalues and bifurcations along the branch.
#
#   hexopt solve problems/protocol1.yaml --workers 4    # -> results/protocol1/
name: protocol1
description: "Speed protocol I (Sect. 3.2, Fig. 11 column I)."
protocol:
  speeds: {start: 0.10, stop: 0.60, num: 51}   # V_des [m/s]
  frequency: {protocol: 1}                     # f(V_des) of protocol I [Hz]
  touchdown: nominal                           # Table 1 feet at every speed
