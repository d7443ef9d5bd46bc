"""highway-env backend: scenes from `road.vehicles` and `road.network`, ego driven by our controller."""
