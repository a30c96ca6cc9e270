"""Default settings of the map and the choice, importable without numpy (for `capsubot --help`)."""

DEFAULT_PERIOD_MIN = 0.020      # s
DEFAULT_PERIOD_MAX = 0.200      # s
DEFAULT_STEP = 0.001            # s, the supply's list step (paper sect. 6.1)
DEFAULT_AMPLITUDE = 12.0        # V

POLICIES = ('nearest', 'fixed_period')
DEFAULT_TOLERANCE = 1e-4   # m/s, near-equal band for the energy tie-break
DEFAULT_HYSTERESIS = 2e-4  # m/s, keep the current point while within this of the target

NO_USABLE_MAP = 'no usable map'
"""How the controller's status message begins while it has no map to drive by (`capsubot up`
refuses to call such a suite ready)."""
