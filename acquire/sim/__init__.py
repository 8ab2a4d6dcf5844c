"""The simulated rig: physically based radiance of a lit translucent sphere, a Bayer sensor, DNG files."""
