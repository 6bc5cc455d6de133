"""hdagap_safety."""
