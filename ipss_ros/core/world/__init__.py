"""The environment both the simulator and the estimators use: ephemeris (skyfield), orbit (SGP4), geomagnetic field (IGRF), Earth albedo (TOMS), rigid-body dynamics and environment torques."""
