"""Analyses of the tactile signal: pose-error readouts, the blocked detector's calibration."""
