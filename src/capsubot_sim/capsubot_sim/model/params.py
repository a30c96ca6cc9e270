"""Model parameters of the capsule robot: the paper's Table 1 and the electromechanical extension.

All values are SI: masses in kg, the spring rate in N/m, forces in N, the
gravitational acceleration in m/s^2, voltages in V, times in s, lengths in
m, the force gradient in 1/m; the friction coefficient, the force exponent,
the coefficient of restitution and the inductance share are dimensionless.

The model family (the paper's ideal model is the special case of the
defaults, reproduced bit for bit; every extension is off at its default):

* coil current normalised to the nominal current, i = I / I_nominal:
  tau(xi) * di/dt = u(t) - i - i * tau'(xi) * xi_dot with u = U(t) / nominal_voltage,
  tau(xi) = coil_time_constant * (1 - beta + beta * g0 / (g0 - xi)),
  beta = inductance_gap_share, g0 = air_gap: the flux-linkage form
  d(L(xi) I)/dt = U - R I of a coil whose inductance grows as the air gap
  closes, divided by R I_nominal (tau = L/R); i * tau'(xi) * xi_dot is the
  back-EMF of the moving core. With beta = 0 (the default) the inductance
  is constant: coil_time_constant * di/dt = u - i, i(0) = 0;
  coil_time_constant = 0 means i = u (the paper's eq. (4));
* force on the core: Fe = F0 * sign(i) * |i|**force_exponent * G(xi), xi the
  core's displacement relative to the housing, positive in the direction in
  which Fe alone pushes it (closing the air gap; as /capsubot/state reports
  it), G(0) = 1 so that F0 is the force at the nominal current and xi = 0:
  G = 1 + force_gradient * xi (linear; valid while G > 0), or, with
  air_gap = g0 > 0, the reluctance form G = (g0 / (g0 - xi))**2, i.e.
  Fe = k i**2 / (g0 - xi)**2 with k = F0 g0**2 for force_exponent = 2 (the
  two are alternatives: the linear law is the reluctance form to first
  order, force_gradient = 2 / g0). F0 stays a parameter of its own rather
  than the co-energy value (1/2) I**2 dL/dxi, which would need R and holds
  only without saturation;
* end stops of the core at xi = -stop_backward and xi = +stop_forward (0: no
  stop on that side), with Newton's coefficient of restitution `restitution`
  (see capsubot_sim.model._kernel for the impact law and resting contact);
* the masses, spring and Coulomb friction of eqs. (1)-(5).
"""
from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

# field name -> (unit, lower bound, lower bound included, upper bound, upper bound included);
# every field must be finite. Upper bounds are physical: a capsule's stroke and gap are below 1 m.
_FIELD_RANGES = {
    'M': ('kg', 0.0, False, math.inf, False),
    'm': ('kg', 0.0, False, math.inf, False),
    'c': ('N/m', 0.0, False, math.inf, False),
    'F0': ('N', 0.0, True, math.inf, False),
    'mu': ('', 0.0, True, math.inf, False),
    'g': ('m/s^2', 0.0, False, math.inf, False),
    'nominal_voltage': ('V', 0.0, False, math.inf, False),
    'coil_time_constant': ('s', 0.0, True, math.inf, False),
    'force_exponent': ('', 0.0, False, math.inf, False),
    'force_gradient': ('1/m', -math.inf, False, math.inf, False),
    'stop_backward': ('m', 0.0, True, 1.0, True),
    'stop_forward': ('m', 0.0, True, 1.0, True),
    'restitution': ('', 0.0, True, 1.0, True),
    'air_gap': ('m', 0.0, True, 1.0, True),
    'inductance_gap_share': ('', 0.0, True, 1.0, False),
}
#: The fields of Table 1 (the ideal model's parameters) and those of the extension.
TABLE1_FIELDS = ('M', 'm', 'c', 'F0', 'mu', 'g')
EXTENSION_FIELDS = ('coil_time_constant', 'force_exponent', 'force_gradient', 'stop_backward', 'stop_forward',
                    'restitution', 'air_gap', 'inductance_gap_share')
#: Every field, in order, with its unit ('' for dimensionless).
FIELDS = tuple(_FIELD_RANGES)
UNITS = {name: spec[0] for name, spec in _FIELD_RANGES.items()}
#: (lower, upper) bound of every field (inf where unbounded), e.g. for parameter descriptors.
BOUNDS = {name: (spec[1], spec[3]) for name, spec in _FIELD_RANGES.items()}


def _range_text(lower: float, lower_inclusive: bool, upper: float, upper_inclusive: bool, unit: str) -> str:
    low = '(-inf' if math.isinf(lower) else f'{"[" if lower_inclusive else "("}{lower:g}'
    high = 'inf)' if math.isinf(upper) else f'{upper:g}{"]" if upper_inclusive else ")"}'
    return f'{low}, {high}' + (f' {unit}' if unit else '')


#: The allowed interval of every field with its unit, e.g. '[0, 1] m' (for files and help texts).
RANGES = {name: _range_text(spec[1], spec[2], spec[3], spec[4], spec[0]) for name, spec in _FIELD_RANGES.items()}
#: One-line descriptions (for parameter descriptors, help texts and files).
DESCRIPTIONS = {
    'M': 'mass of the housing with the solenoid (kg), Table 1',
    'm': 'mass of the core (kg), Table 1',
    'c': 'spring rate (N/m), Table 1',
    'F0': 'solenoid force at the nominal current, xi = 0 (N), Table 1',
    'mu': 'dry friction coefficient of the housing on the ground (-), Table 1',
    'g': 'gravitational acceleration (m/s^2)',
    'nominal_voltage': 'supply voltage that gives the nominal current, i.e. force F0 (V)',
    'coil_time_constant': 'L/R of the coil (s) at xi = 0; 0: the current follows the voltage at once (ideal)',
    'force_exponent': 'n of Fe ~ |i|^n (-); 1: force proportional to the current (ideal)',
    'force_gradient': 'relative change of the force per metre of core travel xi (1/m); 0: ideal',
    'stop_backward': 'distance from xi = 0 to the end stop behind the core, at xi = -stop_backward (m); 0: none',
    'stop_forward': 'distance from xi = 0 to the end stop ahead of the core, at xi = +stop_forward (m); 0: none',
    'restitution': 'coefficient of restitution of the core at an end stop (-), 0 plastic .. 1 elastic',
    'air_gap': 'magnetic air gap at xi = 0 (m), force ~ (air_gap / (air_gap - xi))^2; 0: no gap law',
    'inductance_gap_share': 'share of the coil inductance at xi = 0 that the air gap sets (-), back-EMF; 0: none',
}


@dataclasses.dataclass(frozen=True)
class ModelParams:
    """Physical parameters of the model family; the defaults are the paper's Table 1 and its ideal solenoid.

    M: housing with solenoid (kg), m: core (kg), c: spring rate (N/m),
    F0: solenoid force at the nominal current and xi = 0 (N), mu: dry
    friction coefficient (-), g: gravitational acceleration (m/s^2),
    nominal_voltage: the voltage giving the nominal current (V),
    coil_time_constant: L/R of the coil at xi = 0 (s, >= 0), force_exponent:
    n in Fe ~ |i|^n (> 0), force_gradient: Fe ~ (1 + force_gradient * xi)
    (1/m); stop_backward, stop_forward: distances (m, 0 = no stop, <= 1 m) from
    xi = 0 to the end stops at -stop_backward and +stop_forward;
    restitution: of the core at a stop (0..1); air_gap: the magnetic gap at
    xi = 0 (m, 0 = no gap law; needs 0 < stop_forward < air_gap, a residual
    gap, and force_gradient = 0); inductance_gap_share: the share of the
    inductance at xi = 0 that depends on the gap (0 <= beta < 1; needs
    air_gap > 0). See the module docstring for the equations.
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
    stop_backward: float = 0.0
    stop_forward: float = 0.0
    restitution: float = 0.5
    air_gap: float = 0.0
    inductance_gap_share: float = 0.0

    def __post_init__(self) -> None:
        for name, (unit, lower, inclusive, upper, upper_inclusive) in _FIELD_RANGES.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise ValueError(f'{name} must be a real number, got {value!r}')
            value = float(value)
            ok = (math.isfinite(value) and (value >= lower if inclusive else value > lower)
                  and (value <= upper if upper_inclusive else value < upper))
            if not ok:
                unit_text = f' {unit}' if unit else ''
                if math.isinf(lower):
                    raise ValueError(f'{name} must be finite ({unit or "dimensionless"}), got {value!r}')
                if math.isfinite(upper):
                    raise ValueError(f'{name} must lie in {"[" if inclusive else "("}{lower:g}, {upper:g}'
                                     f'{"]" if upper_inclusive else ")"}{unit_text}, got {value!r}')
                relation = '>=' if inclusive else '>'
                raise ValueError(f'{name} must be finite and {relation} {lower:g}{unit_text}, got {value!r}')
            object.__setattr__(self, name, value)
        if self.air_gap > 0.0:
            if self.force_gradient != 0.0:
                raise ValueError(f'air_gap ({self.air_gap!r} m) and force_gradient ({self.force_gradient!r} 1/m) '
                                 'are alternative force laws: set one of them to 0')
            if not 0.0 < self.stop_forward < self.air_gap:
                raise ValueError(f'air_gap = {self.air_gap!r} m needs a forward stop short of it, '
                                 f'0 < stop_forward < air_gap (a residual gap), got stop_forward = '
                                 f'{self.stop_forward!r} m')
        if self.inductance_gap_share > 0.0 and self.air_gap == 0.0:
            raise ValueError(f'inductance_gap_share = {self.inductance_gap_share!r} needs the air gap it '
                             'depends on: air_gap > 0')

    @property
    def closed_form(self) -> bool:
        """True when the force is a function of time alone (no coil lag, no force gradient or gap law):
        exact kernel (end stops keep it exact)."""
        return self.coil_time_constant == 0.0 and self.force_gradient == 0.0 and self.air_gap == 0.0

    @property
    def ideal(self) -> bool:
        """True for the paper's ideal solenoid: every extension field at its default (no stops either)."""
        return self.closed_form and self.force_exponent == 1.0 and not self.has_stops

    @property
    def has_stops(self) -> bool:
        """True when the core's travel ends at a stop on at least one side."""
        return self.stop_backward > 0.0 or self.stop_forward > 0.0

    @property
    def back_emf(self) -> bool:
        """True when the coil current depends on the core's motion (gap-dependent inductance)."""
        return self.coil_time_constant > 0.0 and self.inductance_gap_share > 0.0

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
        constants[_kernel.K_STOP_BACKWARD] = self.stop_backward
        constants[_kernel.K_STOP_FORWARD] = self.stop_forward
        constants[_kernel.K_RESTITUTION] = self.restitution
        constants[_kernel.K_AIR_GAP] = self.air_gap
        constants[_kernel.K_GAP_SHARE] = self.inductance_gap_share if self.back_emf else 0.0
        stroke = self.stop_backward + self.stop_forward
        constants[_kernel.K_CONTACT_SPEED] = _kernel.CONTACT_REBOUND_RTOL * self.omega * stroke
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
