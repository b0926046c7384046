"""hiercon_mj.contracts."""
