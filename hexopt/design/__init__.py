"""Design optimisation (Sect. 4.3): leg moments, smooth stability-margin and moment
objectives inside the gait NLP, stacked multi-speed optima, and the fixed-hip protocols.

Modules: :mod:`~hexopt.design.moments` (Fig. 15 moments from a simulated gait),
:mod:`~hexopt.design.objectives` (symbolic half-stride Jacobian, root conditions, moment
quadrature), :mod:`~hexopt.design.optimize` (``optimize_design``, ``DesignSpec``,
``OptimumResult``, ``spec_from_problem``), :mod:`~hexopt.design.alternatives` (prescribed
hip torques, torsional hip springs).  Nothing is imported here, to keep ``import hexopt``
light.
"""
