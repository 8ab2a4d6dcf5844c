"""The application layer: the commands (argparse, one module per console script) and the compositions
(calibrate -> lut -> report, the rig factory). Everything else stands below it and never imports it."""
