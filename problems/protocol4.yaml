# Speed protocol IV of Seipel, Holmes & Full (2004), Sect. 3.2:
#   protocol III plus the Appendix touchdown shifts for V_des > 0.25 m/s, as printed
#   (legs 1 and 2 move inward; touchdown: outward is the text's 'forward and out' reading).
#   Column IV of Fig. 11.
#
# Gaits over the insect's speed range, V_des = 0.10 to 0.60 m/s in 0.01 m/s steps, with
# eigenvalues and bifurcations along the branch.
#
#   hexopt solve problems/protocol4.yaml --workers 4    # -> results/protocol4/
name: protocol4
description: "Speed protocol IV (Sect. 3.2, Fig. 11 column IV)."
protocol:
  speeds: {start: 0.10, stop: 0.60, num: 51}   # V_des [m/s]
  frequency: {protocol: 4}                     # f(V_des) of protocol IV [Hz]
  touchdown: appendix                          # Appendix shifts above 0.25 m/s, as printed
