"""The controller contract of the flight computer: what every controller FMU reads and writes.

The system description (`scenarios/hfv-system.toml`) states the same lists for
the master to check; a test proves the two agree.
"""

CONTRACT_INPUTS = ("V", "h", "gamma", "theta", "Q",
                   "V_ref", "V_ref_dot", "h_ref", "h_ref_dot", "h_ref_ddot")
CONTRACT_OUTPUTS = ("Phi", "delta_e")
