"""tep_casadi: the plant and its regulatory layer, the bottom layer.

The Tennessee Eastman process as one symbolic CasADi model: its equations and physical
properties (``equations``, ``thermo``, constants in ``constants``, every index in the one
tag table ``tags``), the model as CasADi functions and their exact derivatives
(``plant``, ``linearize``), compiled with the system C compiler (``codegen``), one plant
instance driven over time (``simulator``, with ``analyzers``, ``noise``, ``rng``),
disturbances and instrument faults (``disturbances``, ``faults``) and the decentralized
control layer with its interlocks (``regulatory``). It imports nothing of the layers
above. Start with ``tags`` and ``regulatory.closed_loop.ClosedLoopSimulator``;
docs/model.md and docs/regulatory.md.
"""
