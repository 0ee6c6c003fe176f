"""LqrController.fmu: the LQR baseline behind the controller contract (a thin pythonfmu wrapper)."""

from controller import lqr  # the builder bundles the laws under a unique name
from controller.fmus import fmu_support  # bundled into that same package


class LqrController(fmu_support.ControllerSlave):
    author = "hfv-cosim"
    description = ("LQR tracking controller with integral action on the V and h errors; gains designed "
                   "at build time on the plant FMU's linearization at trim")
    baked_file = "lqr_design.json"
    fields = staticmethod(lqr.parameter_fields)
    law_inputs = lqr.LAW_INPUTS
    internals = {"int_V": ("integral of the V error", lambda law: law.int_V),
                 "int_h": ("integral of the h error", lambda law: law.int_h)}

    def baked_defaults(self, baked):
        return {**baked, **baked.get("gains", {})}

    def make_law(self, values):
        return lqr.LqrLaw.from_parameters(values)

