"""hiercon_mj.runtime."""
