"""Runtime: wire protocol, bus, clock, nodes, launcher, recorder."""
