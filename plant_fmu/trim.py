"""Trim and linearization of the plant, from the FMU's own model-exchange derivatives.

No equation of the vehicle is repeated here: every derivative comes from
fmi2GetDerivatives of the built FMU.
"""

from __future__ import annotations

import ctypes
import shutil
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Model
from fmpy.fmi3 import FMU3Model

from .fmi2_ctypes import LogCapture, fmu_problem
from .variables import INIT_PARAMETER, INPUTS, STATES

_DBL = ctypes.POINTER(ctypes.c_double)


class TrimError(RuntimeError):
    """No level-flight trim was found (for example outside the actuator limits)."""


class PlantError(RuntimeError):
    """The plant FMU refused a call; the message is the one the FMU logged."""


class PlantModel:
    """The plant FMU (FMI 2.0 or 3.0) instantiated for model exchange: derivatives as a function of (x, u).

    Use as a context manager; parameters are set before initialization.
    """

    def __init__(self, fmu: Path | str, parameters: dict[str, float] | None = None,
                 instance_name: str = "trim"):


        self.fmu_path = Path(fmu)
        problem = fmu_problem(self.fmu_path)
        if problem:
            raise PlantError(f"{self.fmu_path}: {problem}")
        self.md = read_model_description(str(self.fmu_path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        lacks = [n for n in (*STATES, *INPUTS, *INIT_PARAMETER.values()) if n not in self.vr]
        if lacks or self.md.modelExchange is None:
            named = ", ".join(lacks[:6]) + (f" and {len(lacks) - 6} more" if len(lacks) > 6 else "")
            what = [f"the plant's variable{'s' if len(lacks) > 1 else ''} {named}"] if lacks else []
            what += ["a model-exchange interface"] if self.md.modelExchange is None else []
            raise PlantError(f"{self.fmu_path}: not a plant FMU (it lacks {' and '.join(what)})")
        self.start = {v.name: float(v.start) for v in self.md.modelVariables
                      if v.start is not None and v.type in ("Real", "Float64", "Integer", "Int32")}
        parameters = dict(parameters or {})
        unknown = sorted(set(parameters) - set(self.vr))
        if unknown:
            raise KeyError(f"{self.fmu_path.name} has no variable {', '.join(unknown)}")
        self._dir = extract(str(self.fmu_path))
        fmi3 = self.md.fmiVersion == "3.0"
        self.fmu = (FMU3Model if fmi3 else FMU2Model)(guid=self.md.guid, unzipDirectory=self._dir,
                                                      modelIdentifier=self.md.modelExchange.modelIdentifier,
                                                      instanceName=instance_name)
        self.log = LogCapture()
        if fmi3:
            self.fmu.instantiate(logMessage=self.log.fmi3_callback)
            self._get, self._set = self.fmu.getFloat64, self.fmu.setFloat64
            self._get_derivatives = self.fmu.getContinuousStateDerivatives
        else:
            self.fmu.instantiate(callbacks=self.log.callbacks)
            self._get, self._set, self._get_derivatives = self.fmu.getReal, self.fmu.setReal, self.fmu.getDerivatives
        try:
            with self._refused():
                if not fmi3:
                    self.fmu.setupExperiment(startTime=0.0)
                if parameters:
                    self._set([self.vr[k] for k in parameters], list(parameters.values()))
                self.fmu.enterInitializationMode(**({"startTime": 0.0} if fmi3 else {}))
                self.fmu.exitInitializationMode()
                (self.fmu.updateDiscreteStates if fmi3 else self.fmu.newDiscreteStates)()
                self.fmu.enterContinuousTimeMode()
        except PlantError:
            self.fmu.freeInstance()
            shutil.rmtree(self._dir, ignore_errors=True)
            raise
        self._x = np.zeros(len(STATES))
        self._dx = np.zeros(len(STATES))
        self._u_vr = [self.vr[u] for u in INPUTS]

    @contextmanager
    def _refused(self):

        try:
            yield
        except FMICallException as exc:
            raise PlantError(f"{self.fmu_path.name}: {self.log.last() or exc}") from None

    def parameter(self, name: str) -> float:
        """The value of any variable of the FMU as it is now."""
        return float(self._get([self.vr[name]])[0])

    def derivatives(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """State derivatives at state x (order of STATES) and inputs u (order of INPUTS)."""
        self._x[:] = x
        with self._refused():
            self._set(self._u_vr, [float(u[0]), float(u[1])])
            self.fmu.setContinuousStates(self._x.ctypes.data_as(_DBL), len(STATES))
            self._get_derivatives(self._dx.ctypes.data_as(_DBL), len(STATES))
        return self._dx.copy()

    def close(self) -> None:

        try:
            self.fmu.terminate()
        except FMICallException:
            pass  # an instance in the error state cannot terminate; freeing it is enough
        self.fmu.freeInstance()
        shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self) -> "PlantModel":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class TrimPoint:
    """Level, unaccelerated flight at (V, h): states, inputs and the derivative residual there."""

    V: float
    h: float
    alpha: float
    Phi: float
    delta_e: float
    eta1: float
    eta2: float
    residual: dict[str, float] = field(default_factory=dict)
    iterations: int = 0

    @property
    def x(self) -> np.ndarray:
        """The state vector (order of STATES); the actuators sit at the trim inputs."""
        return _state(self.V, self.h, self.alpha, self.eta1, self.eta2, self.Phi, self.delta_e)

    @property
    def u(self) -> np.ndarray:
        return np.array([self.Phi, self.delta_e])

    def start_values(self) -> dict[str, float]:
        """FMU start values that begin the simulation at this trim point."""
        values = {INIT_PARAMETER[s]: float(v) for s, v in zip(STATES, self.x)}
        values.update(Phi=self.Phi, delta_e=self.delta_e, Phi_trim=self.Phi, delta_e_trim=self.delta_e)
        return values

    def as_dict(self) -> dict:
        return {"V": self.V, "h": self.h, "gamma": 0.0, "theta": self.alpha, "alpha": self.alpha,
                "Q": 0.0, "Phi": self.Phi, "delta_e": self.delta_e, "eta1": self.eta1,
                "eta2": self.eta2, "residual": self.residual, "iterations": self.iterations}


_TRIM_EQUATIONS = [STATES.index(s) for s in ("V", "gamma", "Q", "eta1_dot", "eta2_dot")]


def _state(V, h, alpha, eta1, eta2, Phi, delta_e) -> np.ndarray:
    """Level flight (gamma = Q = 0, theta = alpha, no bending rates) as a state vector."""
    values = {"V": V, "h": h, "theta": alpha, "eta1": eta1, "eta2": eta2, "Phi_act": Phi, "delta_e_act": delta_e}
    return np.array([values.get(s, 0.0) for s in STATES])


def trim(fmu: Path | str, V: float = 7700.0, h: float = 85000.0,
         parameters: dict[str, float] | None = None, tol: float = 1e-12,
         max_iterations: int = 50) -> TrimPoint:
    """Find alpha, Phi, delta_e and the bending equilibrium for level flight at (V, h).

    Newton's method on the five nonzero derivatives (V', gamma', Q', eta1'', eta2'')
    with a central-difference Jacobian of the FMU's model-exchange derivatives.
    """
    if not (np.isfinite(V) and V > 0 and np.isfinite(h) and h > 0):
        raise TrimError(f"trim needs a positive finite V and h, got V={V}, h={h}")
    parameters = dict(parameters or {})
    # Search without the actuator limits (a saturated input has no gradient), check them after.
    unlimited = {**parameters, "Phi_min": -1e3, "Phi_max": 1e3, "delta_e_min": -10.0, "delta_e_max": 10.0}
    with PlantModel(fmu, unlimited) as plant:
        limits = {k: parameters.get(k, plant.start[k]) for k in ("Phi_min", "Phi_max", "delta_e_min", "delta_e_max")}

        def unpack(z):
            alpha, phi, de, e1, e2 = z
            return _state(V, h, alpha, e1, e2, phi, de), np.array([phi, de])

        def residual(z):
            x, u = unpack(z)
            return plant.derivatives(x, u)[_TRIM_EQUATIONS]

        z = np.array([np.radians(1.6), 0.3, np.radians(10.0), 1.0, 1.0])
        scale = np.array([1e-6, 1e-6, 1e-6, 1e-6, 1e-6])
        for it in range(1, max_iterations + 1):
            r = residual(z)
            if np.max(np.abs(r)) < tol:
                break
            J = np.empty((5, 5))
            for j in range(5):
                dz = np.zeros(5)
                dz[j] = scale[j]
                J[:, j] = (residual(z + dz) - residual(z - dz)) / (2 * scale[j])
            try:
                step = np.linalg.solve(J, -r)
            except np.linalg.LinAlgError as exc:
                raise TrimError(f"trim at V={V}, h={h}: singular Jacobian ({exc})") from None
            z = z + step
            if not np.all(np.isfinite(z)) or abs(z[0]) > 0.5:
                raise TrimError(f"trim at V={V}, h={h} diverged")
        else:
            raise TrimError(f"trim at V={V}, h={h} did not converge in {max_iterations} iterations "
                            f"(residual {np.max(np.abs(r)):.3g})")
        alpha, phi, de, e1, e2 = (float(v) for v in z)
        if not (limits["Phi_min"] <= phi <= limits["Phi_max"]):
            raise TrimError(f"trim at V={V}, h={h} needs Phi={phi:.4g}, outside "
                            f"[{limits['Phi_min']}, {limits['Phi_max']}]")
        if not (limits["delta_e_min"] <= de <= limits["delta_e_max"]):
            raise TrimError(f"trim at V={V}, h={h} needs delta_e={np.degrees(de):.4g} deg, outside the limits")
        x, u = unpack(z)
        dx = plant.derivatives(x, u)
    return TrimPoint(V=V, h=h, alpha=alpha, Phi=phi, delta_e=de, eta1=e1, eta2=e2,
                     residual={f"der({s})": float(d) for s, d in zip(STATES, dx)}, iterations=it)


def linearize(fmu: Path | str, point: TrimPoint, parameters: dict[str, float] | None = None,
              rel_step: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """A, B of x' = A dx + B du at the operating point, by central differences."""
    x0, u0 = point.x, point.u
    with PlantModel(fmu, parameters, instance_name="linearize") as plant:
        n, m = len(x0), len(u0)
        A, B = np.empty((n, n)), np.empty((n, m))
        for j in range(n):
            d = rel_step * max(1.0, abs(x0[j]))
            e = np.zeros(n)
            e[j] = d
            A[:, j] = (plant.derivatives(x0 + e, u0) - plant.derivatives(x0 - e, u0)) / (2 * d)
        for j in range(m):
            d = rel_step * max(1.0, abs(u0[j]))
            e = np.zeros(m)
            e[j] = d
            B[:, j] = (plant.derivatives(x0, u0 + e) - plant.derivatives(x0, u0 - e)) / (2 * d)
    return A, B
