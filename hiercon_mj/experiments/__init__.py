"""hiercon_mj.experiments."""
