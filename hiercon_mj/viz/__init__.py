"""hiercon_mj.viz."""
