"""hiercon_mj.sets."""
