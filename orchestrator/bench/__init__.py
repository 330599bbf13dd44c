"""Benches and checks that run the services' cores side by side: per-frame timings and errors on
simulator frames (vision_bench, tracker_bench, simdata, synthetic), truth checks (calibration_check,
beam_check, tracker_check) and the replay of a recording through vision and the tracker (reprocess).
Above every service; no service imports it."""
