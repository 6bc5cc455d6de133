"""hdagap_tracking."""
