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
