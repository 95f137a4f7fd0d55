"""asm: the decision layer, abnormal-situation management over a bounded action interface.

The alarms and the invocation policy (``alarms``, ``invocation``), the tiered summary a
supervisor reads (``summary``) and its prompt (``prompt``), the action JSON and its
contract (``protocol``, ``interface``), the validator that judges every proposal on a
shadow (``validator``), the supervisors (``scripted``, ``search``, the model clients in
``llm``) and the scan loop that ties them to a plant (``loop``). It imports
``tep_casadi`` and ``estimation``, never ``scenarios``. Start with ``loop`` and
``protocol``; docs/asm.md.
"""
