# Speed protocol II of Seipel, Holmes & Full (2004), Sect. 3.2:
#   the frequency line f = 10 + 30 (V_des - 0.25) Hz over the whole range (13 Hz at
#   0.35 m/s; the paper gives no numbers, docs/design.md (Conventions) fixes them), nominal feet.
#   Column II of Fig. 11.
#
# Gaits over the insect's speed range, V_des = 0.10 to 0.60 m/s in 0.01 m/s steps, with
# eigenvalues and bifurcations along the branch.
#
#   hexopt solve problems/protocol2.yaml --workers 4    # -> results/protocol2/
name: protocol2
description: "Speed protocol II (Sect. 3.2, Fig. 11 column II)."
protocol:
  speeds: {start: 0.10, stop: 0.60, num: 51}   # V_des [m/s]
  frequency: {protocol: 2}                     # f(V_des) of protocol II [Hz]
  touchdown: nominal                           # Table 1 feet at every speed
