"""Attitude determination: TRIAD / QUEST, the MEKF, the reference vectors (orbit buffer, Sun, IGRF) and the pipeline that sun_mag_attitude and bag_process run."""
