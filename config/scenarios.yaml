# Simulation scenarios for truth_sim (select with the `scenario` parameter).
# Fields: epoch_utc (ISO-8601 UTC), duration_s, ltdn_hours (local time of the descending
# node of the sun-synchronous orbit), attitude_mode (controlled | lvlh | inertial | tumble),
# step_s (sample period, 1 Hz in the paper), initial_error_deg (initial attitude error of the
# truth w.r.t. the orbit frame), optional pass_utc + pass_latitude_deg (phase the orbit so the
# satellite descends through that latitude at that time).
# Table 4 of the paper: spring equinox and summer solstice x LTDN 18:00 and 12:00.

equinox_ltdn18:
  description: "Spring equinox 2021 (sun at the equator), dawn-dusk orbit (Fig. 17a, Table 4)"
  epoch_utc: "2021-03-20T09:37:00Z"
  duration_s: 86400.0
  ltdn_hours: 18.0

equinox_ltdn12:
  description: "Spring equinox 2021, noon orbit (Fig. 17b, Table 4)"
  epoch_utc: "2021-03-20T09:37:00Z"
  duration_s: 86400.0
  ltdn_hours: 12.0

solstice_ltdn18:
  description: "Summer solstice 2021 (subsolar point on the Tropic of Cancer), dawn-dusk orbit (Fig. 17c, Table 4)"
  epoch_utc: "2021-06-21T03:32:00Z"
  duration_s: 86400.0
  ltdn_hours: 18.0

solstice_ltdn12:
  description: "Summer solstice 2021, noon orbit (Fig. 17d, Table 4)"
  epoch_utc: "2021-06-21T03:32:00Z"
  duration_s: 86400.0
  ltdn_hours: 12.0

changsha_pass_20210325:
  description: >-
    The 25 March 2021 03:04:45-03:13:22 UTC pass over the Changsha ground station (Figs. 18-19).
    The paper gives no orbit elements; the pass at about 10:35 local solar time over Changsha
    (28.2 N, 112.9 E) suggests LTDN 10:30, and the orbit is phased to descend through 28.2 N at
    the middle of the pass.
  epoch_utc: "2021-03-25T03:04:45Z"
  duration_s: 517.0
  ltdn_hours: 10.5
  pass_utc: "2021-03-25T03:09:03Z"
  pass_latitude_deg: 28.2

# --- The "realistic" family: the four Table-4 cases with truth that disagrees with the filter.
# `perturbations` holds truth_sim parameter values (ipss_ros/params/truth_sim.py applies them
# where a parameter is left at its default; sources in ipss_ros/core/sim/perturbations.py):
# a 150 nT RMS geomagnetic model error (the 100-300 nT of Swarm residuals to main-field
# models), magnetometer bias 200-400 nT / scale 1-2 % / misalignment ~0.7 deg, thermistor
# offsets up to 3 degC, magnetorquer scale 6-10 % / misalignment ~0.9 deg, a residual dipole
# varying +-30 % around the orbit and +-30 % with illumination, drag (NRLMSIS) and solar
# pressure through a 5 mm centre-of-pressure offset, inertia errors of 5 % / 0.005 kg*m^2,
# 0.1 % wheel speed jitter, a controller steering with a modelled estimate (0.3 deg,
# 0.001 deg/s, 600 s) and the measured field, and the day's cloud field from the TOMS std map.

equinox_ltdn18_realistic:
  description: "equinox_ltdn18 with the realistic truth-only perturbations"
  epoch_utc: "2021-03-20T09:37:00Z"
  duration_s: 86400.0
  ltdn_hours: 18.0
  perturbations: &realistic
    field_error_rms_t: 1.5e-7
    magnetometer_bias_t: [3.0e-7, -2.0e-7, 4.0e-7]
    magnetometer_scale_error: [0.015, -0.01, 0.02]
    magnetometer_misalignment_rad: [0.008, -0.01, 0.006]
    thermistor_bias_max_c: 3.0
    magnetorquer_scale_error: [0.08, -0.06, 0.1]
    magnetorquer_misalignment_rad: [0.01, 0.012, -0.008]
    residual_dipole_orbit_variation: 0.3
    residual_dipole_illumination_variation: 0.3
    aerodynamic_torque: true
    solar_pressure_torque: true
    centre_of_pressure_offset_b_m: [0.003, -0.002, 0.004]
    inertia_error_diagonal: 0.05
    inertia_error_products_kg_m2: 0.005
    wheel_speed_jitter: 0.001
    control_attitude_source: modelled
    control_estimate_error_rad: 0.0052
    control_rate_error_rad_s: 1.7e-5
    cloud_variability: true

equinox_ltdn12_realistic:
  description: "equinox_ltdn12 with the realistic truth-only perturbations"
  epoch_utc: "2021-03-20T09:37:00Z"
  duration_s: 86400.0
  ltdn_hours: 12.0
  perturbations: *realistic

solstice_ltdn18_realistic:
  description: "solstice_ltdn18 with the realistic truth-only perturbations"
  epoch_utc: "2021-06-21T03:32:00Z"
  duration_s: 86400.0
  ltdn_hours: 18.0
  perturbations: *realistic

solstice_ltdn12_realistic:
  description: "solstice_ltdn12 with the realistic truth-only perturbations"
  epoch_utc: "2021-06-21T03:32:00Z"
  duration_s: 86400.0
  ltdn_hours: 12.0
  perturbations: *realistic
