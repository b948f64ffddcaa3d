# Q-SAT IPSS stack parameters. One block per node; every key is a declared parameter
# (a test checks that the keys here equal the node's declared parameters).
# Sources: Zhang & Zhang, "Design and Verification of an Integrated Panoramic Sun Sensor
# atop a Small Spherical Satellite", Sensors 2022, 22, 8130 (eq. N / Table N below).
# Units are SI (REP-103): volt, ampere, ohm, radian where named *_rad; degrees only where
# the key says *_deg; temperatures in degrees Celsius.
#
# Block keys: rcl matches them against the node's fully qualified name. "/**/ipss_driver"
# matches a node named ipss_driver in any namespace (/ipss_driver, /sat1/ipss_driver); a
# node renamed with -r __node:=NAME needs its own "/**/NAME" (or "/ns/NAME") block. Every
# matching block applies, in the order of the file, a later one overriding an earlier one.
# The "/**" block (every node) comes last: a plain "-p key:=value" on the command line joins
# it, and so overrides the node blocks in any namespace.

/**/ipss_driver:
  ros__parameters:
    # Estimator: "ml" (constrained maximum likelihood on the full eq.-6 model, default),
    # "eq8" (Kelly-inverted weighted least squares) or "eq10" (normalised-current WLS).
    method: ml
    # Weights for eq8/eq10: "binary" (eq. 9) or "sin2" (squared slope sin^2(theta)).
    weighting: binary
    # theta_d of eq. 9 [deg]: eq8/eq10 drop cells whose estimated incidence exceeds it (75 deg).
    max_incidence_deg: 75.0
    # Minimum current [A] for a cell to be used, and the eclipse test (no cell above it): the
    # paper's current-threshold culling (Figs. 12-13), valid in any attitude. 0.0125 A = 5 sigma
    # of the 2.5 mA current noise: the large-incidence cells carry most of the information for
    # the ML estimator (the paper's own threshold would be 0.045 A, 26 % of I_max, Fig. 14b).
    min_current_a: 0.0125
    # Opt-in fixed culling: cells whose normal is within albedo_cull_angle_deg [deg] of a fixed
    # nadir_b (unit, body frame) are never used. Right only while Earth-pointing (nadir = +Z_b);
    # in any other attitude it removes lit cells, so it is off (0) by default: the attitude-aware
    # handling below replaces it.
    nadir_b: [0.0, 0.0, 1.0]
    albedo_cull_angle_deg: 0.0
    # Attitude-aware albedo handling (Section 3.1.4). With a fresh attitude (nav_msgs/Odometry on
    # "attitude", the sun_mag_attitude output: pose.orientation = q_ib) and position (gnss/odom),
    # the driver knows the Earth disc and its sunlit part in the body frame and predicts each
    # cell's albedo current by integrating the reflectivity map (the simulator's integration):
    #   model     - the predicted albedo current is a term of the ML model, with a fitted
    #               scale (albedo_fit_scale below) (default);
    #   cull      - the cells whose predicted albedo exceeds albedo_cull_ratio of the solar
    #               irradiance are not used (the paper's yellow region from the real geometry);
    #   threshold - no aiding: attitude and gnss/odom are not subscribed.
    # Stale or missing inputs: the min_current_a threshold alone (mode "threshold", or "none"
    # with min_current_a = 0), in any attitude. The mode in use is published on
    # ipss/albedo_mode and in /diagnostics.
    albedo_mode: model
    # Mean reflectivity map for the prediction: empty = the TOMS-EP mean map shipped with the
    # package (ipss_ros/data/albedo, Fig. 9); "zonal" = the built-in zonal (latitude-band)
    # fallback; else a TOMS mean map file (.dat, 288 x 180, percent).
    albedo_map_file: ""
    # cull mode threshold [-]: fraction of the normal-incidence solar irradiance (0.03 = 5 mA).
    albedo_cull_ratio: 0.03
    # model mode: the ML fit also estimates a scale a on the predicted albedo currents
    # (k I_direct + a I_albedo), under the prior a ~ N(1, albedo_scale_sigma^2): the map is a
    # climatological mean, the day's clouds differ. Fitted in the frames whose predicted albedo
    # carries at least the prior's information on a, else a = 1. 0.55 = the TOMS std / mean
    # ratio (area-weighted); false = the prediction as it is.
    albedo_fit_scale: true
    albedo_scale_sigma: 0.55
    # The prediction is made when an attitude or a gnss/odom fix arrives (not in the frame
    # callback), at most once per this period of stamps [s]; frames read the cached prediction
    # while it is within attitude_timeout_s of their stamp.
    albedo_update_period_s: 1.0
    # Staleness limits [s], frame stamp minus input stamp: attitude_timeout_s for attitude,
    # position_timeout_s for gnss/odom (a fix is extrapolated linearly, r + v dt, to the frame stamp).
    attitude_timeout_s: 2.0
    position_timeout_s: 30.0
    # Input frames: attitude has frame_id inertial_frame_id and child_frame_id frame_id;
    # gnss/odom has frame_id inertial_frame_id or ecef_frame_id (converted; "" = not
    # accepted) and child_frame_id gnss_frame_id, as for sun_mag_attitude.
    inertial_frame_id: eci
    ecef_frame_id: ecef
    gnss_frame_id: qsat_gnss
    # Cells excluded from every estimate (failed or shadowed), 0-based channel numbers.
    disabled_cells: []
    # Moving average over this many consecutive frames (1 = off). The ADC already averages
    # 5 consecutive samples on board (Section 3.1), so the driver default is 1.
    averaging_window: 1
    # 1-sigma voltage error of one frame [V] (5 mV, Table 2): ML noise model and uncertainty.
    voltage_noise_v: 0.005
    # Estimate a common irradiance scale (season +-3.4 %, I_max calibration) jointly (ML).
    estimate_irradiance: true
    # ML fault detection: the post-fit residuals are chi-square tested (false-alarm 1e-6)
    # with the per-cell variance sigma_I^2 + model_error_a^2; model_error_a [A] = 0.003 is the
    # root-sum-square of Table 2's calibration errors (I_max 2 mA, K 10 %, R_p 0.5 %,
    # installation 0.5 deg). A failing fit drops its worst cell, at most max_excluded_cells
    # times, then reports "inconsistent"; a corrupt channel (tens of mA off) is removed this
    # way, and so are the cells lit mostly by the Earth when the albedo is not modelled (up to
    # max_excluded_cells = 6: the Earth disc covers about six cells). ml_iterations: Gauss-Newton
    # iterations (6: the albedo-modelled fit converges in 4-6, bench/bench_albedo_fig13.py).
    model_error_a: 0.003
    ml_iterations: 6
    max_excluded_cells: 6
    # Smallest accepted lambda_min/lambda_max of the used normals' scatter matrix: rejects
    # coplanar or clustered cell sets.
    min_conditioning: 0.02
    # Input screening: voltages below min_voltage_v [V] are not noise around 0 V; above
    # max_voltage_v [V] the cell has left its constant-current region (Fig. 4, 0.45 V), so the
    # reading is a saturated or corrupt ADC word. Thermistor readings outside
    # [min_temp_c, max_temp_c] [degC] are impossible on orbit.
    min_voltage_v: -0.02
    max_voltage_v: 0.5
    min_temp_c: -80.0
    max_temp_c: 125.0
    # Frames stamped more than this ahead of the node clock (wall time, or /clock with
    # use_sim_time) are dropped as future_stamp and never become the stamp gate's reference [s].
    max_future_s: 5.0
    # frame_id of the published sun vector (the body frame).
    frame_id: qsat_body
    # hardware_id of the /diagnostics status: which IPSS unit this driver reads (two
    # satellites, or two sensors, need two ids).
    hardware_id: ipss
    # Period of /diagnostics [s].
    diagnostics_period_s: 1.0
    # Fault detection and isolation across frames (ipss_ros/core/sun/health.py; issue: up to 4
    # failed cells in any mode). Each frame is fitted without the failed cells; every cell is
    # compared with that fit (or, when the frame is inconsistent, with a consistent fit found by
    # leaving fdi_search_depth = 1-2 more lit cells out, never published): residual / sqrt(sigma_I^2 +
    # model_error_a^2) beyond fdi_gate_sigma (8: ~31 mA, above the albedo left on the kept
    # cells and the Table-2 spread) is a disagreement, +1 evidence; an agreeing frame removes
    # fdi_evidence_decay (evidence capped at fdi_max_evidence). At fdi_fail_evidence (10) the
    # cell is failed and excluded (at most
    # fdi_max_failed); it is used again after fdi_recover_frames consecutive agreeing frames over
    # at least fdi_recover_sun_motion_deg of sun motion (a stuck reading never agrees that long).
    # A current above fdi_impossible_current_ratio x I_max(T) disagrees in any frame.
    # Thresholds measured with bench/bench_fdi.py (detection latency, false exclusions).
    fdi: true
    fdi_gate_sigma: 8.0
    fdi_fail_evidence: 10.0
    fdi_evidence_decay: 0.5
    fdi_max_evidence: 30.0
    fdi_recover_frames: 100
    fdi_recover_sun_motion_deg: 20.0
    fdi_max_failed: 6
    fdi_search_depth: 2
    fdi_impossible_current_ratio: 1.5
    # Under a confirmed sun track and without albedo prediction (the threshold fallback) a
    # reading may exceed the fit by fdi_albedo_tolerance_ratio x I_max(T) beyond the gate (the
    # sunlit Earth only adds current; the Earth-facing cells of the noon orbit read up to
    # ~0.2 I_max of it).
    fdi_albedo_tolerance_ratio: 0.2
    # Sun track (same file): the published sun vectors feed a constant-velocity Kalman filter on
    # the sphere (rate 1-sigma fdi_track_rate_deg_s before it is measured, angular acceleration
    # fdi_track_accel_deg_s2 as process noise). After fdi_track_confirm_frames fits on it
    # (0 = no track), a fit more than fdi_track_gate_sigma from the prediction is not
    # published, and a cell whose residual to the predicted direction steps beyond
    # fdi_gate_sigma x sigma_I (plus the prediction's 3-sigma motion) disagrees, unless most
    # cells stepped (the Sun moved: after fdi_track_reacquire_frames such frames the track
    # restarts there) - except a step no body rate up to fdi_max_rate_deg_s explains. Dropped
    # after fdi_track_max_gap_s without a fit on it.
    # The process noise adapts to the body rates: a fading mean (weight fdi_track_adapt_gain)
    # of the innovations of the frames that show no fault (every cell agrees with the fit, none
    # stepped), between fdi_track_accel_deg_s2 and fdi_track_accel_max_deg_s2.
    fdi_track_confirm_frames: 10
    fdi_track_rate_deg_s: 0.1
    fdi_track_accel_deg_s2: 0.001
    fdi_track_adapt_gain: 0.1
    fdi_track_accel_max_deg_s2: 1.0
    fdi_track_gate_sigma: 3.0
    fdi_track_reacquire_frames: 10
    fdi_track_max_gap_s: 60.0
    fdi_max_rate_deg_s: 10.0

/**/truth_sim:
  ros__parameters:
    # Scenario name in scenarios_file (config/scenarios.yaml): equinox_ltdn18, equinox_ltdn12,
    # solstice_ltdn18, solstice_ltdn12 (Table 4) or changsha_pass_20210325 (Figs. 18-19).
    scenario: changsha_pass_20210325
    # Scenarios YAML file; empty = config/scenarios.yaml of this package.
    scenarios_file: ""
    # Random seed of the hardware errors, noise, cloud field and initial attitude.
    seed: 1
    # Simulated seconds per wall-clock second: 1 = real time, 0 = as fast as possible. With
    # a factor above 1 the downstream nodes must run with use_sim_time:=true (/clock).
    real_time_factor: 1.0
    # Simulated duration [s]; 0 = the scenario's own duration.
    duration_s: 0.0
    # Attitude of the truth: empty = the scenario's; controlled (rigid body, wheel, gravity
    # gradient, magnetorquer control), lvlh (ideal Earth pointing), inertial or tumble.
    attitude_mode: ""
    # Earth albedo on the cells (Bhanderi / Basilisk method over a reflectivity grid).
    albedo: true
    # Reflectivity map: empty = the TOMS-EP mean and std maps shipped with the package
    # (ipss_ros/data/albedo, Fig. 9); "zonal" = the built-in zonal (latitude-band) fallback;
    # else a TOMS mean map file (.dat, 288 x 180, percent) and its standard-deviation map
    # (albedo_std_file, needed for cloud_variability with a file; empty = the shipped std map).
    albedo_map_file: ""
    albedo_std_file: ""
    # Truth albedo that is not the mean map: the day's cloud field, a seeded spatially
    # correlated anomaly (500 km) scaled by the TOMS std map (realistic scenarios: true).
    cloud_variability: false
    # Table 2 manufacturing and calibration errors on the simulated cells (I_max spread
    # 167-171 mA, 0.5 deg installation, 0.5 % R_p, 10 % K); false = perfect hardware.
    hardware_errors: true
    # Per-cell fault modes, 16 entries (nominal, dead, stuck_current, stuck_max, stuck_random,
    # random); [] = no faults.
    cell_faults: []
    # The faults act from cell_fault_onset_s (simulated seconds after the start) until
    # cell_fault_end_s (0 = for ever; a finite end makes an intermittent fault), so a
    # replayed bag shows the onset, the driver's detection and its recovery [s].
    cell_fault_onset_s: 0.0
    cell_fault_end_s: 0.0
    # ADC: 1-sigma error of an averaged frame [V] (5 mV, Table 2), reference voltage [V],
    # resolution [bit] (two 12-bit converters) and conversions averaged per frame (5).
    adc_frame_noise_v: 0.005
    adc_reference_voltage_v: 2.5
    adc_bits: 12
    adc_samples_per_frame: 5
    # 1-sigma thermistor error [degC] (Table 2 bounds the temperature error by 3 degC).
    thermistor_noise_c: 1.0
    # 1-sigma magnetometer noise per axis [T] (250 nT, Table 3); optional constant bias [T]
    # (sensor axes) and misalignment of the sensor axes (rotation vector w.r.t. the body
    # axes [rad]). The paper's error budget has neither: zero.
    magnetometer_noise_t: 2.5e-7
    magnetometer_bias_t: [0.0, 0.0, 0.0]
    magnetometer_misalignment_rad: [0.0, 0.0, 0.0]
    # --- Truth-only perturbations (ipss_ros/core/sim/perturbations.py has the sources). All
    # neutral here; the *_realistic scenarios of scenarios.yaml set them (a value set here
    # other than the default overrides the scenario's).
    # Magnetometer scale-factor error per axis [-] (realistic: 1-2 %, with a bias of hundreds
    # of nT and a misalignment of 0.5-1 deg in the two keys above).
    magnetometer_scale_error: [0.0, 0.0, 0.0]
    # Constant per-cell thermistor offset, uniform in +-bound [degC] (Table 2: up to 3 degC).
    thermistor_bias_max_c: 0.0
    # Geomagnetic model error, the crustal + external field IGRF does not have (the filter's
    # reference field is IGRF): RMS magnitude [T] (realistic 100-300 nT; 0 = off), share of the
    # variance in the static Earth-fixed part, its correlation length [m], the correlation time
    # of the time-varying part [s] and that part's gain at the magnetic pole over the equator.
    field_error_rms_t: 0.0
    field_error_static_fraction: 0.5
    field_error_correlation_length_m: 1.0e+6
    field_error_time_constant_s: 1800.0
    field_error_high_latitude_gain: 3.0
    # Magnetorquer: realised / commanded dipole - 1 per axis [-] (realistic 5-10 %) and the
    # misalignment of the coils (rotation vector [rad], ~1 deg). The filter is told the command.
    magnetorquer_scale_error: [0.0, 0.0, 0.0]
    magnetorquer_misalignment_rad: [0.0, 0.0, 0.0]
    # Residual magnetic dipole of the satellite [A*m^2] (body axes; 0.09 A*m^2 in magnitude):
    # constant part, its orbit-periodic variation and its illumination/temperature variation
    # (fractions of the constant part per axis; realistic +-20-50 %) and the thermal lag [s].
    residual_dipole_am2: [0.05, 0.05, 0.05]
    residual_dipole_orbit_variation: 0.0
    residual_dipole_illumination_variation: 0.0
    residual_dipole_thermal_time_constant_s: 1200.0
    # Surface-force torques the filter does not model, through the centre-of-pressure offset
    # (the sphere's centre w.r.t. the centre of mass, body axes [m]; a few mm): drag with the
    # NRLMSIS 2.1 density (pymsis) for F10.7 [sfu] and Ap, and solar radiation pressure.
    # Sphere cross-section [m^2] (510 mm, Table 1), C_D, C_R.
    aerodynamic_torque: false
    solar_pressure_torque: false
    centre_of_pressure_offset_b_m: [0.0, 0.0, 0.0]
    cross_section_area_m2: 0.2043
    drag_coefficient: 2.2
    radiation_pressure_coefficient: 1.3
    atmosphere_f107_sfu: 80.0
    atmosphere_ap: 10.0
    # Truth inertia = Table 3 with per-element errors: 1-sigma relative error of each moment
    # [-] and 1-sigma error of each product [kg*m^2] (the filter keeps its own inertia).
    inertia_error_diagonal: 0.0
    inertia_error_products_kg_m2: 0.0
    # Bias-wheel speed jitter: 1-sigma relative speed error [-] and its correlation time [s].
    wheel_speed_jitter: 0.0
    wheel_speed_jitter_time_constant_s: 30.0
    # What the magnetic controller steers with: truth (true attitude and field, the old
    # simplification) or modelled (truth + Gauss-Markov attitude [rad] and rate [rad/s] errors
    # of this 1-sigma per axis and correlation time [s], and the measured field).
    control_attitude_source: truth
    control_estimate_error_rad: 0.0
    control_rate_error_rad_s: 0.0
    control_estimate_time_constant_s: 600.0
    # 1-sigma GNSS noise per axis: position [m] and velocity [m/s].
    gnss_position_noise_m: 5.0
    gnss_velocity_noise_m_s: 0.05
    # Frame ids: the body frame and the inertial frame (Earth-centred, GCRS axes), and the
    # child_frame_id of gnss/odom: the GNSS fix frame, at the satellite with axes parallel to
    # the inertial frame (an Odometry twist is expressed in its child frame, so twist.linear is
    # then truly the inertial velocity in inertial axes).
    body_frame_id: qsat_body
    inertial_frame_id: eci
    gnss_frame_id: qsat_gnss
    # Shut the node down (exit 0) after the last epoch of the scenario.
    exit_when_done: true
    # Start publishing only once ipss/raw, magnetometer and gnss/odom each have this many
    # subscribers; 0 = at once (discovery takes seconds: a fast simulation would otherwise lose
    # its first epochs to consumers that are still matching).
    wait_for_subscribers: 0

/**/sun_mag_attitude:
  ros__parameters:
    # Estimator: "mekf" (gyro-free multiplicative EKF propagating Euler's equations,
    # initialised from QUEST; estimates attitude and body rate) or "quest" (single frame).
    estimator: mekf
    # Filter inertia [kg*m^2], body frame, row-major 3x3: Table 3 (products of inertia taken as
    # matrix entries). The paper's simulations run the filter with a 10 % inertia error.
    inertia_b_kg_m2: [0.6349, 0.0023, -0.0086, 0.0023, 0.7960, 0.0019, -0.0086, 0.0019, 0.6238]
    # Bias momentum wheel (Table 3): rotor inertia [kg*m^2], speed [rad/s] (2000 rpm) about
    # wheel_axis_b (unit, body frame). -Y_b puts the wheel momentum along the orbit normal,
    # the spin direction that gives the Earth-pointing attitude roll/yaw stiffness.
    wheel_inertia_kg_m2: 1.067e-4
    wheel_speed_rad_s: 209.43951
    wheel_axis_b: [0.0, -1.0, 0.0]
    # 1-sigma magnetometer noise per axis [T] (250 nT, Table 3); the angular sigma of a field
    # reading is this over |B|.
    magnetometer_noise_t: 2.5e-7
    # Sun vector 1-sigma [rad]: sun_sigma_rad when no ipss/sun_quality message matches the
    # stamp; sun_model_error_rad is added in quadrature to the driver's a-posteriori sigma
    # (white: 0.3 deg). The slowly varying part of the sun-vector error (albedo on the used
    # cells, the uncalibrated cell spread of Table 2: ~0.5-1 deg, changing as the Sun moves
    # across the body) is a filter state instead: a first-order Gauss-Markov bias of
    # steady-state 1-sigma sun_bias_sigma_rad (1 deg) and correlation time
    # sun_bias_time_constant_s (1800 s); 0 disables it. Tuned with bench/bench_table4.py.
    sun_sigma_rad: 0.052
    sun_model_error_rad: 0.0052
    sun_bias_sigma_rad: 0.0175
    sun_bias_time_constant_s: 1800.0
    # Process noise: white torque noise density [N*m/sqrt(Hz)] (unmodelled torques, the
    # inertia error), and whether to estimate a random-walk disturbance torque with density
    # disturbance_noise_nm_rt_s [N*m/sqrt(s)] while the magnetorquer command is known
    # (magnetorquer/dipole), uncommanded_disturbance_noise_nm_rt_s without it (the control
    # torque, ~2e-6 N*m changing by ~2e-9 N*m per second, is then a disturbance).
    torque_noise_nm_rt_hz: 1.0e-7
    estimate_disturbance_torque: true
    disturbance_noise_nm_rt_s: 3.0e-10
    uncommanded_disturbance_noise_nm_rt_s: 3.0e-8
    # Residual magnetic dipole of the spacecraft [A*m^2], body frame, estimated as a random
    # walk (density [A*m^2/sqrt(s)], initial 1-sigma); its torque (m_cmd + m_r) x B is
    # modelled with the IGRF field. 3e-4 follows a dipole that varies by +-30 % of 0.05 A*m^2
    # around the orbit and with the illumination (the mismatch matrix, README); 1e-5 fitted
    # only a constant one. A magnetorquer command is held for at most
    # dipole_command_timeout_s [s] (the controller commands at 1 Hz, Table 3).
    estimate_residual_dipole: true
    residual_dipole_noise_am2_rt_s: 3.0e-4
    initial_residual_dipole_sigma_am2: 0.1
    # residual_dipole_time_constant_s > 0 makes it a first-order Gauss-Markov process instead
    # (correlation time [s], steady-state 1-sigma noise * sqrt(tau / 2)); 0 = random walk.
    residual_dipole_time_constant_s: 0.0
    dipole_command_timeout_s: 5.0
    # Magnetometer calibration states (README "Magnetometer calibration and the field model's
    # error"): a bias b_m [T] (200-400 nT on a COTS magnetometer) and a 3x3 matrix D of scale,
    # non-orthogonality and misalignment (1-2 %, 0.5-1 deg): the reading is
    # (I + D) B_b + e_f + b_m. With either estimated the magnetometer updates with its reading in
    # tesla (3-DOF NIS), its 1-sigma per axis magnetometer_noise_t and field_model_error_t (the
    # white part of the reference field's own error: crustal and external fields IGRF lacks,
    # 100-300 nT RMS in low orbit) in quadrature; e_f, the correlated part, is a state below.
    estimate_magnetometer_bias: true
    initial_magnetometer_bias_sigma_t: 5.0e-7
    magnetometer_bias_noise_t_rt_s: 1.0e-11
    estimate_magnetometer_scale: true
    # Priors: bias 1-sigma per axis [T]; the symmetric part of D (scale, non-orthogonality)
    # and its antisymmetric part (the misalignment, 1-sigma per axis [rad]): the misalignment is
    # observable only against the sun vector and the dynamics (not about a sun line fixed in the
    # body, as on a dawn-dusk orbit), so its prior is what bounds it there.
    initial_magnetometer_scale_sigma: 0.02
    initial_magnetometer_misalignment_sigma_rad: 0.0087
    magnetometer_scale_noise_rt_s: 1.0e-8
    field_model_error_t: 5.0e-8
    # The correlated part of the reference field's error as a first-order Gauss-Markov state
    # (body axes): steady-state 1-sigma [T] (0 = not estimated) and correlation time [s]; the
    # crustal field decorrelates over ~1000 km (~130 s along the track), the external over
    # ~30 min.
    field_error_sigma_t: 1.0e-7
    field_error_time_constant_s: 600.0
    # Innovation gate on the normalised innovation squared of a 2-DOF vector update
    # (chi-square 99.9 % = 13.82); rejected updates are counted in /diagnostics.
    gate_nis: 13.82
    # Re-initialise from QUEST after this long without an accepted update [s].
    max_outage_s: 3600.0
    # QUEST initialisation: largest stamp difference of the sun/field pair [s]. The filter
    # starts from the fit of an attitude and a constant body rate to init_epochs QUEST
    # solutions within init_window_s [s] (weighted least squares; the rate from their sequence,
    # not from an assumed pointing; where the fitted rate agrees with the orbit-frame rate, chi-
    # square(3) 99.9 %, that rate joins as a prior of 1-sigma initial_rate_sigma_rad_s [rad/s]);
    # init_epochs 1 starts it from one QUEST with the orbit-frame rate as the rate prior.
    pair_window_s: 0.5
    init_epochs: 30
    init_window_s: 60.0
    initial_rate_sigma_rad_s: 0.002
    # J2 extrapolation of the orbit beyond the last GNSS fix is trusted this long [s].
    orbit_max_extrapolation_s: 30.0
    # Measurements stamped more than max_future_s [s] ahead of the node clock are dropped. A
    # stamp is processed as soon as its sun vector and field reading are both in, or
    # max_wait_s [s] (wall time) after its first message (eclipse, a lost message).
    max_future_s: 5.0
    max_wait_s: 0.2
    # Frame ids: inertial (frame_id of attitude), body (child_frame_id), orbit (Euler angles).
    inertial_frame_id: eci
    body_frame_id: qsat_body
    orbit_frame_id: orbit
    # Input frames (every other header.frame_id is dropped, counted as drop.wrong_frame).
    # gnss/odom: frame_id the inertial frame or ecef_frame_id (ITRS, what a GNSS receiver
    # reports; converted with the simulator's Earth-rotation model, skyfield's ITRS rotation,
    # velocity included: v_i = R_ei^T (v_e + w_E x r_e); empty = not accepted); child_frame_id
    # gnss_frame_id, the fix frame at the satellite with axes parallel to frame_id (an Odometry
    # twist is expressed in its child frame). magnetometer: the body frame or
    # magnetometer_frame_id (empty = body only), whose orientation in the body frame is
    # magnetometer_q_bm (x, y, z, w; v_b = R(q_bm) v_m, as a static transform body -> sensor).
    ecef_frame_id: ecef
    gnss_frame_id: qsat_gnss
    magnetometer_frame_id: qsat_magnetometer
    magnetometer_q_bm: [0.0, 0.0, 0.0, 1.0]
    # hardware_id of the /diagnostics status (the attitude-determination function of this
    # satellite's ADCS).
    hardware_id: sun_mag_attitude
    # Period of /diagnostics [s].
    diagnostics_period_s: 1.0

/**:
  ros__parameters:
    # ---- IPSS cell model, shared by ipss_driver (nominal model) and truth_sim (the nominal
    # ---- model its simulated hardware perturbs) ----
    # Cell normals n_i in the body frame qsat_body, 16 x (x, y, z), cell order = ADC channel
    # order. The paper says "evenly distributed"; we use the 16-point Thomson (minimum
    # Coulomb energy) configuration, cell 0 on +Z_b, cell 1 in the +X_b/Z_b half-plane
    # (regenerate: python -m ipss_ros.tools.make_layout). Coverage: see README.
    cell_normals: [
         0.000000000, -0.000000000,  1.000000000,   # cell  0
         0.881306893, -0.000000000,  0.472544347,   # cell  1
        -0.976294119,  0.216439657,  0.001915121,   # cell  2
         0.624683665, -0.763234996, -0.165053504,   # cell  3
        -0.559516002,  0.292776253, -0.775386297,   # cell  4
        -0.275551860,  0.942020653, -0.191489587,   # cell  5
         0.330286839,  0.721859982,  0.608135487,   # cell  6
        -0.543352423,  0.578739974,  0.608135007,   # cell  7
        -0.218306963, -0.975878270,  0.001916491,   # cell  8
         0.255375816,  0.397138810, -0.881512313,   # cell  9
         0.624684988,  0.763234017, -0.165053028,   # cell 10
        -0.688385609, -0.437623736,  0.578455460,   # cell 11
        -0.736665348, -0.509215713, -0.444998340,   # cell 12
         0.304141149, -0.689914725,  0.656898648,   # cell 13
         0.082630705, -0.504395722, -0.859509815,   # cell 14
         0.894961987, -0.031945953, -0.444997189    # cell 15
    ]
    # Sense (payload) resistor R_p [ohm]; V = I * R_p (Fig. 3, Fig. 5: a 2-ohm precise resistor).
    sense_resistance_ohm: 2.0
    # I_max,T0: photocurrent at normal incidence and T0 [A]; median of 167..171 mA (Fig. 4).
    i_max_t0_a: 0.169
    # K of eq. 5 [A/degC]: I_max = I_max,T0 - K (T - T0); 0.53 mA/degC (Section 3.1).
    temp_coeff_a_per_c: 0.00053
    # T0 of eqs. 4-5, the calibration temperature [degC] (25 degC).
    t0_c: 25.0
    # Kelly slope a of eq. 4 [A/rad]. The paper gives no value; 0.014 A/rad is the
    # least-squares fit of eq. 4 (theta_th = 55 deg) to the standard Kelly-cosine table
    # of silicon cells (relative response 0.98 at 60, 0.94 at 70, 0.80 at 80, 0.50 at 85 deg);
    # the current then reaches zero at about 87.3 deg (at T0).
    kelly_a_a_per_rad: 0.014
    # theta_th of eq. 4 [deg]: above it the response falls below the cosine law (55 deg).
    kelly_threshold_deg: 55.0
