"""Model parameters of the capsule robot: the paper's Table 1 and the electromechanical extension.

All values are SI: masses in kg, the spring rate in N/m, forces in N, the
gravitational acceleration in m/s^2, voltages in V, times in s, the force
gradient in 1/m; the friction coefficient and the force exponent are
dimensionless.

The model family (the paper's ideal model is the special case of the
defaults, reproduced bit for bit):

* coil current normalised to the nominal current, i = I / I_nominal:
  coil_time_constant * di/dt = u(t) - i with u = U(t) / nominal_voltage and
  i(0) = 0; coil_time_constant = 0 means i = u (the paper's eq. (4));
* force on the core: Fe = F0 * sign(i) * |i|**force_exponent * (1 + force_gradient * xi),
  xi the core's displacement relative to the housing, positive in the
  direction in which Fe alone pushes it (as /capsubot/state reports it);
* the masses, spring and Coulomb friction of eqs. (1)-(5).
"""
from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

# field name -> (unit, lower bound, lower bound included); every field must be finite.
_FIELD_RANGES = {
    'M': ('kg', 0.0, False),
    'm': ('kg', 0.0, False),
    'c': ('N/m', 0.0, False),
    'F0': ('N', 0.0, True),
    'mu': ('', 0.0, True),
    'g': ('m/s^2', 0.0, False),
    'nominal_voltage': ('V', 0.0, False),
    'coil_time_constant': ('s', 0.0, True),
    'force_exponent': ('', 0.0, False),
    'force_gradient': ('1/m', -math.inf, False),
}
#: The fields of Table 1 (the ideal model's parameters) and those of the extension.
TABLE1_FIELDS = ('M', 'm', 'c', 'F0', 'mu', 'g')
EXTENSION_FIELDS = ('coil_time_constant', 'force_exponent', 'force_gradient')
#: Every field, in order, with its unit ('' for dimensionless).
FIELDS = tuple(_FIELD_RANGES)
UNITS = {name: unit for name, (unit, _, _) in _FIELD_RANGES.items()}
#: One-line descriptions (for parameter descriptors, help texts and files).
DESCRIPTIONS = {
    'M': 'mass of the housing with the solenoid (kg), Table 1',
    'm': 'mass of the core (kg), Table 1',
    'c': 'spring rate (N/m), Table 1',
    'F0': 'solenoid force at the nominal current, xi = 0 (N), Table 1',
    'mu': 'dry friction coefficient of the housing on the ground (-), Table 1',
    'g': 'gravitational acceleration (m/s^2)',
    'nominal_voltage': 'supply voltage that gives the nominal current, i.e. force F0 (V)',
    'coil_time_constant': 'L/R of the coil (s); 0: the current follows the voltage at once (ideal)',
    'force_exponent': 'n of Fe ~ |i|^n (-); 1: force proportional to the current (ideal)',
    'force_gradient': 'relative change of the force per metre of core travel xi (1/m); 0: ideal',
}


@dataclasses.dataclass(frozen=True)
class ModelParams:
    """Physical parameters of the model family; the defaults are the paper's Table 1 and its ideal solenoid.

    M: housing with solenoid (kg), m: core (kg), c: spring rate (N/m),
    F0: solenoid force at the nominal current and xi = 0 (N), mu: dry
    friction coefficient (-), g: gravitational acceleration (m/s^2),
    nominal_voltage: the voltage giving the nominal current (V),
    coil_time_constant: L/R of the coil (s, >= 0), force_exponent: n in
    Fe ~ |i|^n (> 0), force_gradient: Fe ~ (1 + force_gradient * xi) (1/m).
    See the module docstring for the equations.
    """

    M: float = 0.193
    m: float = 0.074
    c: float = 256.23
    F0: float = 1.25
    mu: float = 0.29
    g: float = 9.81
    nominal_voltage: float = 12.0
    coil_time_constant: float = 0.0
    force_exponent: float = 1.0
    force_gradient: float = 0.0

    def __post_init__(self) -> None:
        for name, (unit, lower, inclusive) in _FIELD_RANGES.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise ValueError(f'{name} must be a real number, got {value!r}')
            value = float(value)
            ok = math.isfinite(value) and (value >= lower if inclusive else value > lower)
            if not ok:
                unit_text = f' {unit}' if unit else ''
                if math.isinf(lower):
                    raise ValueError(f'{name} must be finite ({unit or "dimensionless"}), got {value!r}')
                relation = '>=' if inclusive else '>'
                raise ValueError(f'{name} must be finite and {relation} {lower:g}{unit_text}, got {value!r}')
            object.__setattr__(self, name, value)

    @property
    def closed_form(self) -> bool:
        """True when the force is a function of time alone (no coil lag, no force gradient): exact kernel."""
        return self.coil_time_constant == 0.0 and self.force_gradient == 0.0

    @property
    def ideal(self) -> bool:
        """True for the paper's ideal solenoid: every extension field at its default."""
        return self.closed_form and self.force_exponent == 1.0

    def force_at_voltage(self, voltage: float) -> float:
        """Steady force (N) at xi = 0 under a constant voltage U (V): F0 sign(u) |u|^n, u = U / nominal_voltage."""
        if self.force_exponent == 1.0:
            return self.F0 * voltage / self.nominal_voltage
        u = voltage / self.nominal_voltage
        return math.copysign(self.F0 * abs(u) ** self.force_exponent, u) if u != 0.0 else 0.0

    @property
    def N(self) -> float:
        """Magnitude of the sliding friction force, N = mu (M + m) g (N)."""
        return self.mu * (self.M + self.m) * self.g

    @property
    def omega(self) -> float:
        """Natural angular frequency of housing and core on the spring, eq. (7) (rad/s)."""
        return math.sqrt(self.c * (self.M + self.m) / (self.M * self.m))

    @property
    def natural_period(self) -> float:
        """2 pi / omega (s): the paper's dimensionless period 2 pi in seconds."""
        return 2.0 * math.pi / self.omega

    @property
    def velocity_scale(self) -> float:
        """F0 omega / c (m/s): V / velocity_scale is the paper's dimensionless velocity."""
        return self.F0 * self.omega / self.c

    @property
    def time_scale(self) -> float:
        """1 / omega (s): t / time_scale is the paper's dimensionless time omega t."""
        return 1.0 / self.omega

    @functools.cached_property
    def kernel_constants(self) -> np.ndarray:
        """The constants the compiled kernels work with (see model._kernel, model._kernel)."""
        return self.integrator_constants()

    def integrator_constants(self, steps_per_period: float | None = None) -> np.ndarray:
        """Kernel constants; steps_per_period sets the integrator's accuracy (default 60, see model._kernel)."""
        from capsubot_sim.model import _kernel
        constants = _kernel.make_constants(self.M, self.m, self.c, self.N)
        constants[_kernel.K_ENGINE] = (_kernel.ENGINE_CLOSED_FORM if self.closed_form
                                       else _kernel.ENGINE_INTEGRATOR)
        constants[_kernel.K_F0] = self.F0
        constants[_kernel.K_COIL_TAU] = self.coil_time_constant
        constants[_kernel.K_EXPONENT] = self.force_exponent
        constants[_kernel.K_GRADIENT] = self.force_gradient
        steps = _kernel.DEFAULT_STEPS_PER_PERIOD if steps_per_period is None else float(steps_per_period)
        if not (math.isfinite(steps) and steps >= 8.0):
            raise ValueError(f'steps_per_period must be finite and >= 8, got {steps_per_period!r}')
        constants[_kernel.K_STEPS_PER_PERIOD] = steps
        return constants

    def replace(self, **changes: float) -> ModelParams:
        """A copy with some fields changed (validated like the constructor)."""
        unknown = sorted(set(changes) - set(_FIELD_RANGES))
        if unknown:
            raise ValueError(f'unknown model parameter(s) {unknown}; known: {list(_FIELD_RANGES)}')
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, float]:
        """Every field as a plain dict (SI), e.g. for YAML or JSON."""
        return {name: getattr(self, name) for name in _FIELD_RANGES}

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> ModelParams:
        """Parameters from a dict; missing keys take the defaults, unknown keys are an error."""
        unknown = sorted(set(values) - set(_FIELD_RANGES))
        if unknown:
            raise ValueError(f'unknown model parameter(s) {unknown}; known: {list(_FIELD_RANGES)}')
        return cls(**dict(values))
