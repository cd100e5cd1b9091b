"""Poincare maps of the gait: the one event-corrected map builder (:mod:`.poincare`: half
stride, full stride, k strides, with exact Jacobians) and its eigen-analysis
(:mod:`.stability`)."""
