"""The prototype's measurements of the paper's sect. 7 as points to identify a model from (no rclpy).

The paper publishes no table of measured velocities, only what was fitted
to them. The points are built from that alone:

* at each Fig. 2 period (0.66 and 1.10 * 2 pi), eq. (15) with Table 3's
  parameters, V = A sin(pi (tau - tau_c) / omega_s), at tau in steps of
  DUTY_STEP strictly between the sine's outer zeros tau_c -+ omega_s (where
  the measured V(tau) falls to zero at the ends, sect. 7.1; beyond them the
  sine is no description of the data). Its uncertainty is the band of the fit
  (Table 3's standard errors by the delta method), at least Table 2's
  smallest, UNCERTAINTY_FLOOR. The sign of A is the text's (see
  capsubot_sim.paper_measurements.MEASURED_EQ15);
* V = 0 at the sign changes of Fig. 10 (tau = 0.3 at 0.82 * 2 pi, tau = 0.7
  at 0.77 * 2 pi), with the uncertainty ZERO_UNCERTAINTY (the paper gives
  none; about that of the eq. (15) points near their zeros).

In SI with Table 1's scales, as the paper's dimensionless units are: T =
omega_T / omega, V = V_dimensionless * F0 omega / c; the on-voltage is the
nominal voltage (the force F0).
"""
from __future__ import annotations

import math

import numpy as np

from capsubot_calibration.points import MeasuredPoints
from capsubot_sim.model import ModelParams
from capsubot_sim.paper_measurements import MEASURED_EQ15, MEASURED_SIGN_CHANGES_2PI

DUTY_STEP = 0.05
UNCERTAINTY_FLOOR = 0.0008  # dimensionless: Table 2's smallest uncertainty
ZERO_UNCERTAINTY = 0.002  # dimensionless


def eq15_band(duty: np.ndarray, tau_c: tuple[float, float], omega_s: tuple[float, float],
              amplitude: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """(V, its standard uncertainty) of eq. (15) at the duties, from (value, standard error) of each
    parameter (independent errors, delta method); dimensionless."""
    (centre, centre_error), (width, width_error), (a, a_error) = tau_c, omega_s, amplitude
    phase = math.pi * (duty - centre) / width
    value = a * np.sin(phase)
    d_a = np.sin(phase)
    d_centre = -a * np.cos(phase) * math.pi / width
    d_width = -a * np.cos(phase) * phase / width
    band = np.sqrt((d_a * a_error) ** 2 + (d_centre * centre_error) ** 2 + (d_width * width_error) ** 2)
    return value, band


def section7_points(reference: ModelParams | None = None) -> MeasuredPoints:
    """The sect. 7 points (module docstring) in SI, with the scales of `reference` (Table 1)."""
    reference = ModelParams() if reference is None else reference
    omega, scale = reference.omega, reference.velocity_scale
    period, duty, velocity, sigma, origin = [], [], [], [], []
    for omega_t_2pi, fit in MEASURED_EQ15.items():
        centre, width = fit['tau_c'][0], fit['omega_s'][0]
        steps = np.arange(1, round(1.0 / DUTY_STEP)) * DUTY_STEP
        inside = np.round(steps[(steps > centre - width) & (steps < centre + width)], 12)
        value, band = eq15_band(inside, fit['tau_c'], fit['omega_s'], fit['A'])
        period += [omega_t_2pi * 2.0 * math.pi / omega] * inside.size
        duty += list(inside)
        velocity += list(value * scale)
        sigma += list(np.maximum(band, UNCERTAINTY_FLOOR) * scale)
        origin += [f'eq. (15), Table 3, omega T = {omega_t_2pi:.2f} * 2 pi, tau = {t:.2f}' for t in inside]
    for sign_duty, omega_t_2pi in MEASURED_SIGN_CHANGES_2PI.items():
        period.append(omega_t_2pi * 2.0 * math.pi / omega)
        duty.append(sign_duty)
        velocity.append(0.0)
        sigma.append(ZERO_UNCERTAINTY * scale)
        origin.append(f'Fig. 10 sign change, tau = {sign_duty:g} at omega T = {omega_t_2pi:.2f} * 2 pi')
    n = len(period)
    return MeasuredPoints(np.array(period), np.array(duty), np.full(n, reference.nominal_voltage),
                          np.array(velocity), np.array(sigma), tuple(origin))
