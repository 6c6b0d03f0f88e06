"""Analyses of the tactile signal: pose-error readouts, the blocked detector's calibration, the
first attempt against geometric capture, the yaw's signal in a blocked grasp."""
