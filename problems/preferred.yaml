# The preferred gait of Seipel, Holmes & Full (2004), Sect. 3.1.
#
# Protocol I at the animal's preferred speed: V_des = 0.25 m/s, stride frequency f = 10 Hz,
# Table 1 animal (m = 2.5 g, I = 2.04e-7 kg m^2, k = 1 N/m), nominal foot touchdown points.
# The paper finds a stable straight gait here; docs/design.md notes the hind leg of each tripod
# lifts off first, a little before pi/Omega.  Every key not shown takes its default
# (see `hexopt validate problems/preferred.yaml`).
#
#   hexopt solve problems/preferred.yaml          # -> results/preferred/
name: preferred
description: "Protocol I at the preferred speed: V_des = 0.25 m/s, f = 10 Hz (Sect. 3.1)."
protocol:
  speeds: [0.25]            # V_des [m/s]
  frequency: {protocol: 1}  # protocol I: f = 10 Hz at every speed
  touchdown: nominal        # Table 1 feet
