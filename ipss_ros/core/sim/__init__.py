"""The simulated satellite behind truth_sim: the IPSS sensor model (truth to ADC telemetry), the magnetic controller and the simulator loop with its scenarios."""
