"""hil: a soft-real-time co-simulator for testing wind-turbine pitch controllers against a realistic grid.

Physics lives in hil.grid (phasor TSA), hil.emt (EMT study area, DFIG), hil.control (pitch controllers);
hil.runtime carries the co-simulation framework (wire, bus, clock, nodes, launcher, recorder).
"""
__version__ = "0.1.0"
