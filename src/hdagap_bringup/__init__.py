"""hdagap_bringup."""
