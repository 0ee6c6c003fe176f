"""HfvReference.fmu: the command schedule through the prefilter (a thin pythonfmu wrapper)."""

import math

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status

from controller import reference as laws  # the builder bundles the laws under a unique name

CHANNELS = ("V", "h")
STEP_SLOTS = 4
NEVER = 1e9  # a step time that no run reaches: the slot is unused


class HfvReference(Fmi2Slave):
    author = "hfv-cosim"
    description = ("Reference generator: step commands per channel through the second-order prefilter "
                   "x'' + 2 zeta_f omega_f x' + omega_f^2 x = omega_f^2 x_cmd (exact zero-order hold)")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.zeta_f, self.omega_f = 0.95, 0.03
        self.V_init, self.h_init = 7700.0, 85000.0
        par = dict(causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed)
        out = dict(causality=Fmi2Causality.output, initial=Fmi2Initial.exact)
        self.register_variable(Real("zeta_f", description="prefilter damping ratio", **par))
        self.register_variable(Real("omega_f", description="prefilter natural frequency [rad/s]", **par))
        for ch in CHANNELS:
            self.register_variable(Real(f"{ch}_init", description=f"initial {ch} command and reference", **par))
            for k in range(1, STEP_SLOTS + 1):
                setattr(self, f"{ch}_step{k}_time", NEVER)
                setattr(self, f"{ch}_step{k}_value", 0.0)
                self.register_variable(Real(f"{ch}_step{k}_time", description=(
                    f"time of {ch} command step {k} [s] ({NEVER:g}: unused)"), **par))
                self.register_variable(Real(f"{ch}_step{k}_value", description=(
                    f"{ch} command from step {k} on"), **par))
        for ch in CHANNELS:
            for suffix, what in (("", "reference"), ("_dot", "its rate"), ("_ddot", "its acceleration")):
                setattr(self, f"{ch}_ref{suffix}", 0.0)
                self.register_variable(Real(f"{ch}_ref{suffix}", description=f"{ch} {what}", **out))
        self._filters = {}

    def exit_initialization_mode(self):
        self._filters = {}
        for ch in CHANNELS:
            steps = [(getattr(self, f"{ch}_step{k}_time"), getattr(self, f"{ch}_step{k}_value"))
                     for k in range(1, STEP_SLOTS + 1)]
            steps = [(t, v) for t, v in steps if t < NEVER]
            try:
                self._filters[ch] = laws.Prefilter(getattr(self, f"{ch}_init"), steps, self.zeta_f, self.omega_f)
            except ValueError as exc:
                self.log(f"channel {ch}: {exc}", Fmi2Status.error)
                raise
        self._publish(self._t0)

    def setup_experiment(self, start_time, stop_time, tolerance):
        self._t0 = start_time

    _t0 = 0.0

    def _publish(self, t):
        for ch, f in self._filters.items():
            x, dx, ddx = f.outputs(t)
            setattr(self, f"{ch}_ref", x)
            setattr(self, f"{ch}_ref_dot", dx)
            setattr(self, f"{ch}_ref_ddot", ddx)

    def do_step(self, current_time, step_size):
        if not (math.isfinite(step_size) and step_size > 0):
            self.log(f"step size must be positive and finite, got {step_size}", Fmi2Status.error)
            return False
        for f in self._filters.values():
            f.advance(current_time, step_size)
        self._publish(current_time + step_size)
        return True

    def _get_fmu_state(self):
        state = super()._get_fmu_state()
        state["_filter_states"] = {ch: f.state() for ch, f in self._filters.items()}
        return state

    def _set_fmu_state(self, state):
        filters = state.pop("_filter_states", {})
        super()._set_fmu_state(state)
        for ch, s in filters.items():
            self._filters[ch].set_state(s)
