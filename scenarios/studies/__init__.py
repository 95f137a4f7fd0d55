"""The studies: each runs the plant again (episodes re-run, proposals re-judged, faults
injected) and measures something a campaign alone cannot show. ``validator``: the
validator's settings re-checked on a campaign's logged starts; ``counterfactual``: those
settings re-run whole; ``soundness``: every verdict labelled by the true counterfactual;
``shadow_step``: the shadow's step against its error; ``detection`` and ``isolation``: the
estimators' fault detection and isolation. A study may draw with ``scenarios.report``;
the report, which draws only what a campaign wrote, never runs a study.
"""
