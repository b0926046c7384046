"""hiercon_mj.mpc."""
