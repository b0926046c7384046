"""hiercon_mj.planning."""
