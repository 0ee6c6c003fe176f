"""The co-simulation master, its command-line interface and the FMI helpers it uses."""
