"""hiercon_mj.tracking."""
