# Monte-Carlo campaign of the simulated Q-SAT stack (truth_sim's simulator + ipss_driver's batch
# estimator + sun_mag_attitude's filter, in-process, no DDS):
#
#   python -m ipss_ros.tools.campaign config/campaign_example.yaml [--workers N | --scheduler tcp://HOST:PORT]
#
# The format is documented in ipss_ros/tools/campaign.py (module docstring) and in the README.
# Relative paths are relative to this file.

campaign:
  runs: 100                 # number of runs
  seed: 2026                # campaign seed: run i draws everything from numpy default_rng([seed, i])
  # one drawn per run, uniformly (config/scenarios.yaml): the four orbits of Table 4
  scenarios: [equinox_ltdn18, equinox_ltdn12, solstice_ltdn18, solstice_ltdn12]
  duration_s: 5670.0        # one orbit (94.5 min at 6871 km); 0 = the scenario's own (24 h)
  settle_s: 600.0           # attitude / rate / NEES statistics start after this [s] (as Table 4)
  converged_deg: 1.0        # convergence time: attitude error below this to the end of the run [deg]
  commands: true            # the filter is told the magnetorquer commands (magnetorquer/dipole)
  params_file: ""           # empty = the package's config/qsat.yaml (nominal truth, driver, filter)
  scenarios_file: ""        # empty = the package's config/scenarios.yaml
  albedo_map_file: ""       # TOMS mean reflectivity map; empty = the built-in zonal albedo model
  output: ../out/campaign_example

# TARGET: {dist: fixed|uniform|normal|choice, ..., size: n, apply: set|scale|add}
# TARGET = sim.<SimConfig field path> (the truth) or filter.<PipelineConfig field path> (the estimator).
# Drawn per run in this order. The Table-2 magnitudes below are the bounds realise_cells draws
# each cell's error within (uniform in +-bound per cell, seeded by the run's simulator seed).
perturbations:
  # Table 2, manufacturing and calibration (the magnitude itself dispersed around the paper's value)
  sim.hardware_errors.installation_error_rad: {dist: uniform, low: 0.0, high: 0.00873}    # 0 ... 0.5 deg tilt per cell
  sim.hardware_errors.sense_resistance_error: {dist: uniform, low: 0.0, high: 0.005}      # R_p within +-0 ... 0.5 %
  sim.hardware_errors.temp_coeff_error: {dist: uniform, low: 0.0, high: 0.10}             # K within +-0 ... 10 %
  # Table 2, sampling
  sim.adc.frame_noise_v: {dist: uniform, low: 0.004, high: 0.006}                         # 1-sigma ADC frame error [V]
  sim.adc.thermistor_noise_c: {dist: uniform, low: 0.5, high: 3.0}                        # 1-sigma thermistor error [degC]
  # Table 3 and the environment
  sim.inertia.inertia_b_kg_m2: {dist: normal, mean: 1.0, sigma: 0.05, apply: scale}       # true inertia 5 % (1-sigma) off Table 3
  sim.magnetometer.noise_t: {dist: uniform, low: 2.0e-7, high: 3.0e-7}                    # 1-sigma per axis [T] around 250 nT
  sim.magnetometer.bias_t: {dist: normal, mean: 0.0, sigma: 5.0e-8, size: 3}              # constant bias per axis [T]
  sim.residual_dipole_am2: {dist: uniform, low: -0.1, high: 0.1, size: 3}                 # residual magnetic dipole [A m^2]
  sim.scenario.initial_error_deg: {dist: uniform, low: 1.0, high: 5.0}                    # initial attitude error of the truth [deg]
  # the estimator's model error (Section 4.2: the filter's inertia 10 % off)
  filter.mekf.inertia.inertia_b_kg_m2: {dist: fixed, value: 1.1, apply: scale}
