"""Safety layer of hdagap: trajectory-tracking reference control and the SSA filter (pure).

* :mod:`hdagap_safety.reference`: ``u_r`` toward the plan's next waypoint.
* :mod:`hdagap_safety.ssa`: safety index and the SSA filter (paper section 6).
* :mod:`hdagap_safety.qp2d`: the exact two-variable QP the filter solves.
* :mod:`hdagap_safety.controller`: reference + SSA + goal stop, one call per control step.
"""
