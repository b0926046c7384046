"""hiercon_mj.sim."""
