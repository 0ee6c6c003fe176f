"""HfvReference.fmu: the command schedule through the prefilter (a thin pythonfmu wrapper)."""

from controller import reference  # the builder bundles the laws under a unique name
from controller.fmus import fmu_support  # bundled into that same package


class HfvReference(fmu_support.LawSlave):
    author = "hfv-cosim"
    description = ("Reference generator: step commands per channel through the second-order prefilter "
                   "x'' + 2 zeta_f omega_f x' + omega_f^2 x = omega_f^2 x_cmd (exact zero-order hold)")
    fields = staticmethod(reference.parameter_fields)
    outputs = reference.OUTPUTS
    descriptions = reference.OUTPUT_DOCS

    def make_law(self, values):
        return reference.ReferenceLaw(values)

    def initial_outputs(self):
        return self.law.outputs(self.start_time)

    def step_law(self, t, dt, inputs):
        return self.law.step(t, dt)
