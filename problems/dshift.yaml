# The hip-shift experiment of Sect. 4.3 (Seipel, Holmes & Full 2004): protocol IV inputs
# with the front hips (legs 1, 4) moved forward and the hind hips (legs 3, 6) backward by
# 2 mm, the middle hips unchanged, and l_i(t) kept as designed for the unshifted hips.
# The paper reports that every such gait had an eigenvalue outside the unit circle.
# hexopt.paper.sect43 runs the whole experiment (shifts 1-3 mm, l_i kept and recomputed);
# this file gives one case to the command line.
#
#   hexopt solve problems/dshift.yaml            # -> results/dshift/
#   hexopt solve problems/dshift.yaml --set protocol.l_follows_shift=true
name: dshift
description: "Protocol IV with front hips +2 mm and hind hips -2 mm (Sect. 4.3), l_i kept."
protocol:
  speeds: [0.15, 0.2, 0.25]       # V_des [m/s]: where protocol IV runs stably unshifted
  frequency: {protocol: 4}
  touchdown: appendix
  d_shift_m: [0.002, 0.0, -0.002]  # hips of legs 1-3 along e2 [m], mirrored to 4-6
  l_follows_shift: false
