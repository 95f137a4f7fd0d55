"""estimation: the operator's model of the plant, from what is measured.

The EKF on the CasADi model (``ekf``, its compiled arithmetic ``ekf_compiled``), fault
detection and isolation on its innovations (``fdi``, ``glr``; the data-driven comparator
``svi``), consistency residuals (``residuals``), linearized sensitivity tables
(``sensitivity``) and the what-if simulator that runs a shadow from an estimate
(``whatif``). It imports ``tep_casadi`` only: never ``asm`` or ``scenarios``, and never
the true plant's state. Start with ``ekf.PlantEKF`` and ``whatif``; docs/estimation.md.
"""
