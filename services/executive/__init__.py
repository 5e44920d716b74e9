"""Executive level shared by the gateway and the simulator: MRAC speed control, watchdog, e-stop (Section 5.3)."""
