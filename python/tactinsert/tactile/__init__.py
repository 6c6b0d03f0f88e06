"""Tactile sensing: the simulated GelSlim, marker tracking, the sensor pair, blocked or not."""
