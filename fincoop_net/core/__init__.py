"""Pure math of the algorithm: no I/O, no processes, no network."""
