"""hiercon_mj.spec."""
