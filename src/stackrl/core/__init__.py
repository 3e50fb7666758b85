"""Pure functions: networks, losses and backups, the Stackelberg actor direction, solvers."""
