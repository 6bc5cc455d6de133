"""hdagap_planner."""
