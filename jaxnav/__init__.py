"""jaxnav: INS + UWB fusion positioning in JAX (the two-level error model of Li et al., Sensors
2023, and beyond).  Importing the package imports nothing heavy; the modules are

rotation, mechanization, noise_model        quaternions, the strapdown step, IMU error model
models (basic, two_level, eskf, augment)     state models with analytic F, G, H
filter, smooth                               the one EKF engine (lax.scan) and the RTS smoother
denoise, noise                               SURE-Shrink prefilter, Allan / noise identification
io, flight, calibrate, config, pipeline      data, start-up calibration, presets, the methods
sweep, tune                                  vmapped sweeps, gradient tuning
metrics, report, plots, cli                  evaluation and the command line
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("jaxnav")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"
