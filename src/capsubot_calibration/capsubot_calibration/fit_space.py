"""The coordinates an identification fits in (no rclpy).

Every fitted parameter is mapped to an internal coordinate u on which the
optimiser works within a box, chosen so that any u in the box gives a valid
model (ModelParams never raises) and a confidence interval computed in u
maps back inside the physical range:

* log (u = ln value) for the positive parameters: masses, spring, F0, mu,
  g, nominal voltage, force exponent, coil time constant, the stops;
* logit (u = ln(v / (1 - v))) for the shares in (0, 1): restitution and
  inductance_gap_share;
* the residual gap in log for air_gap: u = ln(air_gap - stop_forward), so
  the forward stop always lies short of the gap; a fitted stop_forward
  under a fixed gap is that gap's fraction, in logit;
* linear (u = value / 10 1/m) for force_gradient, which may have either sign.

Each parameter has physical bounds (where the local fit may go) and a
search range (the box the global stage samples, e.g. a coil lag of 0.1 to
30 ms), both in SI; --range NAME=LOW:HIGH replaces both by the user's.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence

import numpy as np

from capsubot_sim.model import ModelParams
from capsubot_sim.model.params import FIELDS, UNITS

LOG, LOGIT, LINEAR, RESIDUAL_GAP, GAP_FRACTION = 'log', 'logit', 'linear', 'residual gap', 'gap fraction'
LINEAR_SCALE = 10.0  # 1/m: force_gradient's u = value / LINEAR_SCALE

# The field of the masses, spring, gravity and voltage: searched within a factor of 3 of the start.
RELATIVE_SEARCH = ('M', 'm', 'c', 'g', 'nominal_voltage')
RELATIVE_SEARCH_FACTOR = 3.0
# Physical bounds (SI) where the fit may go; for air_gap those of the residual gap air_gap - stop_forward.
PHYSICAL_BOUNDS = {
    'M': (1e-4, 100.0), 'm': (1e-4, 100.0), 'c': (1e-2, 1e6), 'F0': (1e-3, 1e3), 'mu': (1e-4, 10.0),
    'g': (0.01, 100.0), 'nominal_voltage': (0.01, 1e3), 'coil_time_constant': (1e-6, 1.0),
    'force_exponent': (0.1, 10.0), 'force_gradient': (-1e4, 1e4), 'stop_backward': (1e-5, 0.45),
    'stop_forward': (1e-5, 0.45), 'restitution': (1e-4, 1.0 - 1e-4), 'air_gap': (1e-6, 0.5),
    'inductance_gap_share': (1e-4, 0.99),
}
# The global stage's box (SI) for the parameters not in RELATIVE_SEARCH (air_gap: the residual gap).
SEARCH_RANGES = {
    'F0': (0.1, 20.0), 'mu': (0.02, 1.5), 'coil_time_constant': (1e-4, 0.03), 'force_exponent': (0.5, 3.0),
    'force_gradient': (-100.0, 100.0), 'stop_backward': (5e-4, 0.02), 'stop_forward': (5e-4, 0.02),
    'restitution': (0.05, 0.95), 'air_gap': (2e-4, 0.02), 'inductance_gap_share': (0.02, 0.9),
}
# Where a parameter starts when the start model's value lies outside its coordinate's domain
# (0: the extension switched off), SI.
SWITCHED_ON = {'coil_time_constant': 1.5e-3, 'stop_backward': 5e-3, 'stop_forward': 5e-3, 'air_gap': 2e-3,
               'inductance_gap_share': 0.3}


def _logit(value: float) -> float:
    return math.log(value / (1.0 - value))


def _expit(u: float) -> float:
    return 1.0 / (1.0 + math.exp(-u)) if u >= 0.0 else math.exp(u) / (1.0 + math.exp(u))


def parse_range(text: str) -> tuple[str, tuple[float, float]]:
    """'NAME=LOW:HIGH' (SI) as (name, (low, high)); ValueError naming what is wrong."""
    name, sep, span = text.partition('=')
    low_text, colon, high_text = span.partition(':')
    name = name.strip()
    if not sep or not colon:
        raise ValueError(f'--range {text!r}: expected NAME=LOW:HIGH (SI units), e.g. F0=1.0:1.6')
    if name not in FIELDS:
        raise ValueError(f'--range {text!r}: unknown parameter {name!r}; known: {", ".join(FIELDS)}')
    try:
        low, high = float(low_text), float(high_text)
    except ValueError:
        raise ValueError(f'--range {text!r}: LOW and HIGH must be numbers (SI units)') from None
    if not (math.isfinite(low) and math.isfinite(high) and low < high):
        raise ValueError(f'--range {text!r}: need finite LOW < HIGH')
    return name, (low, high)


@dataclasses.dataclass(frozen=True)
class Coordinate:
    """How one fitted parameter maps to its internal coordinate u (see the module docstring).

    kind: LOG, LOGIT, LINEAR, RESIDUAL_GAP or GAP_FRACTION; bounds: (low, high) of u where the fit
    may go; search: (low, high) of u that the global stage samples.
    """

    name: str
    kind: str
    bounds: tuple[float, float]
    search: tuple[float, float]

    def to_internal(self, value: float, context: ModelParams) -> float:
        """u of a value (SI); context: the model the value belongs to (for the gap coordinates)."""
        if self.kind == LOG:
            return math.log(value)
        if self.kind == LOGIT:
            return _logit(value)
        if self.kind == LINEAR:
            return value / LINEAR_SCALE
        if self.kind == RESIDUAL_GAP:
            return math.log(value - context.stop_forward)
        return _logit(value / context.air_gap)

    def from_internal(self, u: float, stop_forward: float = math.nan, air_gap: float = math.nan) -> float:
        """The value (SI) at u; the gap coordinates need the stop or gap they are relative to."""
        if self.kind == LOG:
            return math.exp(u)
        if self.kind == LOGIT:
            return _expit(u)
        if self.kind == LINEAR:
            return u * LINEAR_SCALE
        if self.kind == RESIDUAL_GAP:
            return stop_forward + math.exp(u)
        return air_gap * _expit(u)

    def to_bound_values(self, low: float, high: float, context: ModelParams) -> tuple[float, float]:
        """(low, high) in SI as u; for the gap coordinates low/high are the residual gap or the fraction."""
        if self.kind == RESIDUAL_GAP:
            return math.log(low), math.log(high)
        if self.kind == GAP_FRACTION:
            return _logit(low), _logit(high)
        return self.to_internal(low, context), self.to_internal(high, context)


class FitSpace:
    """The fitted parameters' coordinates around a start model: u <-> ModelParams.

    names: the fitted fields, in order; start: the model whose other fields stay fixed;
    ranges: name -> (low, high) SI replacing a parameter's bounds and search range (for
    air_gap the gap itself). Raises ValueError for a combination the model family does not
    have (air_gap with force_gradient, a gap without a forward stop short of it).
    """

    def __init__(self, names: Sequence[str], start: ModelParams,
                 ranges: Mapping[str, tuple[float, float]] | None = None):
        self.names = tuple(names)
        self.start = start
        ranges = dict(ranges or {})
        unknown = sorted(set(ranges) - set(self.names))
        if unknown:
            raise ValueError(f'--range given for {", ".join(unknown)}, which --fit does not fit')
        gap_on = start.air_gap > 0.0 or 'air_gap' in self.names
        if gap_on and ('force_gradient' in self.names or start.force_gradient != 0.0):
            raise ValueError('air_gap and force_gradient are alternative force laws: fit one of them, from a '
                             'start model with the other at 0')
        if 'air_gap' in self.names and start.air_gap == 0.0 and 'stop_forward' not in self.names \
                and start.stop_forward == 0.0:
            raise ValueError('air_gap needs a forward stop short of the gap: give the start model a '
                             'stop_forward, or fit stop_forward too')
        if 'inductance_gap_share' in self.names and not gap_on:
            raise ValueError('inductance_gap_share needs the air gap it depends on: fit air_gap too, or start '
                             'from a model with air_gap > 0')
        self.coordinates = tuple(self._coordinate(name, ranges.get(name)) for name in self.names)
        self.index = {name: i for i, name in enumerate(self.names)}

    def _coordinate(self, name: str, user_range: tuple[float, float] | None) -> Coordinate:
        start = self.start
        if name == 'air_gap':
            kind = RESIDUAL_GAP
        elif name == 'stop_forward' and start.air_gap > 0.0 and 'air_gap' not in self.names:
            kind = GAP_FRACTION
        elif name in ('restitution', 'inductance_gap_share'):
            kind = LOGIT
        elif name == 'force_gradient':
            kind = LINEAR
        else:
            kind = LOG
        probe = Coordinate(name, kind, (0.0, 0.0), (0.0, 0.0))
        if kind == GAP_FRACTION:
            physical = search = (1e-3, 1.0 - 1e-3)
            if user_range is not None:
                physical = search = (user_range[0] / start.air_gap, user_range[1] / start.air_gap)
        elif user_range is not None:
            physical = search = user_range
            if kind == RESIDUAL_GAP:  # the user's range is that of the gap itself
                stop = start.stop_forward
                physical = search = (max(user_range[0] - stop, PHYSICAL_BOUNDS['air_gap'][0]), user_range[1] - stop)
        else:
            physical = PHYSICAL_BOUNDS[name]
            if name in RELATIVE_SEARCH:
                value = getattr(start, name)
                search = (value / RELATIVE_SEARCH_FACTOR, value * RELATIVE_SEARCH_FACTOR)
            else:
                search = SEARCH_RANGES[name]
        low, high = physical
        lower_limit, upper_limit = _domain(kind)
        if not (lower_limit < low < high < upper_limit) or (kind == GAP_FRACTION and not 0.0 < low < high < 1.0):
            unit = UNITS[name]
            raise ValueError(f'--range {name}: {low:g} to {high:g} {unit} is outside what {name} can be'.rstrip())
        bounds = probe.to_bound_values(low, high, start)
        search_u = probe.to_bound_values(max(search[0], low), min(search[1], high), start)
        return Coordinate(name, kind, bounds, search_u)

    def __len__(self) -> int:
        return len(self.names)

    @property
    def lower(self) -> np.ndarray:
        return np.array([c.bounds[0] for c in self.coordinates])

    @property
    def upper(self) -> np.ndarray:
        return np.array([c.bounds[1] for c in self.coordinates])

    @property
    def search_lower(self) -> np.ndarray:
        return np.array([c.search[0] for c in self.coordinates])

    @property
    def search_upper(self) -> np.ndarray:
        return np.array([c.search[1] for c in self.coordinates])

    def clip(self, u: np.ndarray) -> np.ndarray:
        """u moved into the bounds (strictly inside, as least_squares needs)."""
        span = self.upper - self.lower
        return np.clip(u, self.lower + 1e-9 * span, self.upper - 1e-9 * span)

    def model(self, u: np.ndarray, base: ModelParams | None = None) -> ModelParams:
        """The model at u (the other fields from base, default the start model)."""
        base = self.start if base is None else base
        values: dict[str, float] = {}
        order = sorted(range(len(self.names)), key=lambda i: self.coordinates[i].kind == RESIDUAL_GAP)
        for i in order:  # the residual gap after the forward stop it is relative to
            coordinate = self.coordinates[i]
            stop = values.get('stop_forward', base.stop_forward)
            values[coordinate.name] = coordinate.from_internal(float(u[i]), stop_forward=stop, air_gap=base.air_gap)
        return base.replace(**values)

    def internal(self, params: ModelParams) -> np.ndarray:
        """u of a model's fitted fields, a field outside its coordinate's domain (e.g. a coil time constant
        of 0: the lag switched off) replaced by a small switched-on value; clipped into the bounds."""
        u = np.empty(len(self.names))
        for i, coordinate in enumerate(self.coordinates):
            value = getattr(params, coordinate.name)
            if coordinate.kind == RESIDUAL_GAP:
                stop = params.stop_forward if params.stop_forward > 0.0 else SWITCHED_ON['stop_forward']
                value = value if value > stop else stop + SWITCHED_ON['air_gap']
                u[i] = math.log(value - stop)
                continue
            if coordinate.kind == GAP_FRACTION:
                fraction = value / params.air_gap
                u[i] = _logit(fraction if 0.0 < fraction < 1.0 else 0.5)
                continue
            if coordinate.kind in (LOG, LOGIT) and not value > 0.0:
                value = SWITCHED_ON.get(coordinate.name, 0.5)
            if coordinate.kind == LOGIT and not value < 1.0:
                value = 0.99
            u[i] = coordinate.to_internal(value, params)
        return self.clip(u)

    def similarity(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The coordinates of the family's similarity, or None where the fit cannot follow it.

        Scaling every force and length by lambda, (F0, mu, stops, air gap, 1 / force_gradient)
        -> lambda times them, with masses and spring kept, scales every velocity by lambda (the
        forces, and with them the displacements, grow by lambda on the same time scale). Returns
        (indices of the log coordinates that shift by ln lambda, indices of the linear ones that
        divide by lambda) when F0 and mu are fitted and no fixed length or gradient is nonzero.
        """
        if 'F0' not in self.index or 'mu' not in self.index:
            return None
        for name in ('stop_backward', 'stop_forward', 'air_gap', 'force_gradient'):
            if name not in self.index and getattr(self.start, name) != 0.0:
                return None
        shifted = [i for i, c in enumerate(self.coordinates) if c.name in ('F0', 'mu', 'stop_backward',
                                                                            'stop_forward', 'air_gap')]
        divided = [i for i, c in enumerate(self.coordinates) if c.name == 'force_gradient']
        return np.array(shifted, dtype=int), np.array(divided, dtype=int)

    def scaled(self, u: np.ndarray, factor: float) -> np.ndarray:
        """u of the similar model whose velocities are `factor` times u's (see similarity), clipped."""
        similar = self.similarity()
        if similar is None:
            raise ValueError('the fitted parameters cannot follow the similarity (see FitSpace.similarity)')
        shifted, divided = similar
        scaled = np.array(u, dtype=float)
        scaled[shifted] += math.log(factor)
        scaled[divided] /= factor
        return self.clip(scaled)

    def derivative(self, u: np.ndarray) -> np.ndarray:
        """d value / d u of each fitted parameter at u (SI per unit of u), for standard errors."""
        model = self.model(u)
        slopes = np.empty(len(self.names))
        for i, coordinate in enumerate(self.coordinates):
            value = getattr(model, coordinate.name)
            if coordinate.kind == LOG:
                slopes[i] = value
            elif coordinate.kind == LOGIT:
                slopes[i] = value * (1.0 - value)
            elif coordinate.kind == LINEAR:
                slopes[i] = LINEAR_SCALE
            elif coordinate.kind == RESIDUAL_GAP:
                slopes[i] = value - model.stop_forward
            else:
                fraction = value / model.air_gap
                slopes[i] = model.air_gap * fraction * (1.0 - fraction)
        return slopes


def _domain(kind: str) -> tuple[float, float]:
    """The open interval of SI values a coordinate can represent (residual gap and fraction apart)."""
    if kind == LINEAR:
        return -math.inf, math.inf
    if kind == LOGIT:
        return 0.0, 1.0
    if kind == GAP_FRACTION:
        return -math.inf, math.inf
    return 0.0, math.inf
