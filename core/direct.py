"""Direct rider-torque estimate of eq. (17): the handlebar's equation of motion solved for ``τ_h``.

    τ_h = J_eq θ̈_h + β_eq θ̇_h + τ_sp − N_1 k_t i                          (eq. 17)

``β_eq`` is the *mechanical* damping: the current is measured, so the back-EMF is already in
``i`` and must not be counted again as damping (``β'_eq`` of eq. 7 would).

``θ̇_h`` and ``θ̈_h`` come from a state-variable filter ``H(s) = ω_c²/(s² + 2ζω_c s + ω_c²)``
on the angle (:mod:`core.derivatives`), and the current and the friction torque go through
the *same* ``H`` so that every term carries the same delay: eq. (17) is linear, so

    J s²Hθ + β sHθ + H τ_sp − N_1 k_t H i = H τ_h,

the estimate is exactly the rider torque seen through ``H`` whenever the friction direction is
right. The angle and current are sampled measurements, so the filter uses the triangle hold.
The friction direction is the encoder's, with deadband and hysteresis (:mod:`core.friction`),
shared with the observers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core import friction as fr
from core.derivatives import Svf, SvfState, design_svf, filter_signal, svf_initial_state, svf_step
from core.handlebar import HandlebarParams
from core.observer import ObserverSpec, TorqueEstimate


@dataclass(frozen=True, eq=False)
class DirectEstimator:
    """Parameters of the direct estimate (eq. 17). Immutable.

    Attributes
    ----------
    plant : HandlebarParams
        ``J_eq``, mechanical ``β_eq``, ``N_1``, ``k_t``, ``β_s``.
    dt : float
        Sample time [s].
    svf : Svf
        The one low-pass ``H`` applied to angle and current (triangle hold).
    friction : FrictionParams
        ``β_s`` and the direction detector's thresholds.
    """

    plant: HandlebarParams
    dt: float
    svf: Svf
    friction: fr.FrictionParams


@dataclass(frozen=True)
class DirectState:
    """Filter states of angle, current and friction torque, and the friction detector's."""

    angle: SvfState
    current: SvfState
    friction_torque: SvfState
    friction: fr.FrictionState


def matched_cutoff_hz(spec: ObserverSpec, dt: float, zeta: float = 0.7071) -> float:
    """SVF cutoff [Hz] whose estimate lags a slow torque like the observer designed for
    ``spec``: the two estimators are then compared at equal speed.

    Notes
    -----
    ``H = ω_c²/(s² + 2ζω_c s + ω_c²)`` lags by ``2ζ/ω_c``; the observer by
    :meth:`ObserverSpec.lag_s` at every rate (its pair is placed so), hence
    ``ω_c = 2ζ / L``. With ζ = 0.7071 the overshoot is 4.3 %, inside the paper's 5 %.
    """
    if not (math.isfinite(zeta) and 0.0 < zeta < 1.0):
        raise ValueError(f"zeta must be in (0, 1), got {zeta!r}")
    if spec.settling_time_s <= 2.0 * dt:
        raise ValueError(f"settling_time_s = {spec.settling_time_s:g} s is not above two samples")
    return 2.0 * zeta / spec.lag_s(dt) / (2.0 * math.pi)


def design_direct(
    plant: HandlebarParams,
    dt: float,
    cutoff_hz: float | None = None,
    *,
    spec: ObserverSpec | None = None,
    zeta: float = 0.7071,
    friction: fr.FrictionParams | None = None,
) -> DirectEstimator:
    """Design the direct estimator.

    Parameters
    ----------
    plant : HandlebarParams
    dt : float
        Sample time [s].
    cutoff_hz : float, optional
        SVF cutoff [Hz]; default :func:`matched_cutoff_hz` of ``spec`` (5.0 Hz for the
        paper's 0.2 s at 100 Hz).
    spec : ObserverSpec, optional
        Used only for the default cutoff (default: the paper's).
    zeta : float
        SVF damping ratio.
    friction : FrictionParams, optional
        Direction-detector thresholds (default: ``FrictionParams(plant.beta_s)``).
    """
    if cutoff_hz is None:
        cutoff_hz = matched_cutoff_hz(spec if spec is not None else ObserverSpec(), dt, zeta)
    svf = design_svf(cutoff_hz, dt, zeta=zeta, hold="foh")
    if friction is None:
        friction = fr.FrictionParams(beta_s=plant.beta_s)
    elif not math.isclose(friction.beta_s, plant.beta_s, rel_tol=1e-12, abs_tol=1e-15):
        raise ValueError(
            f"friction.beta_s = {friction.beta_s!r} differs from plant.beta_s = {plant.beta_s!r}"
        )
    return DirectEstimator(plant=plant, dt=float(dt), svf=svf, friction=friction)


def direct_initial_state(d: DirectEstimator, angle_rad: float, current_a: float) -> DirectState:
    """Filters at rest on the first measurement, friction direction stuck.

    The first measurement then goes through :func:`direct_step` like every other one.
    """
    return DirectState(
        angle=svf_initial_state(angle_rad),
        current=svf_initial_state(current_a),
        friction_torque=svf_initial_state(fr.friction_output(d.friction, fr.STUCK).tau_sp_nm),
        friction=fr.friction_initial_state(d.friction, angle_rad),
    )


def _torque(p: HandlebarParams, ddtheta, dtheta, tau_sp, current):
    return p.J_eq * ddtheta + p.beta_eq * dtheta + tau_sp - p.N_1 * p.k_t * current  # eq. 17


def direct_step(
    d: DirectEstimator, s: DirectState, angle_rad: float, current_a: float
) -> tuple[DirectState, TorqueEstimate]:
    """One sample of eq. (17) on the filtered angle derivatives, current and friction.

    Returns
    -------
    DirectState, TorqueEstimate
        ``angle_rad``, ``current_a``, ``velocity_rad_s`` of the estimate are the filtered
        ``Hθ_h``, ``H i``, ``sHθ_h``.

    Notes
    -----
    ``τ̂_h = J_eq s²Hθ + β_eq sHθ + H[β_s d] − N_1 k_t H i`` with ``d`` the friction
    direction from the encoder (:func:`core.friction.friction_step`).
    """
    friction, out = fr.friction_step(d.friction, s.friction, angle_rad, d.dt)
    angle_state, (theta_f, dtheta_f, ddtheta_f) = svf_step(d.svf, s.angle, angle_rad)
    current_state, (current_f, _, _) = svf_step(d.svf, s.current, current_a)
    torque_state, (tau_sp_f, _, _) = svf_step(d.svf, s.friction_torque, out.tau_sp_nm)
    tau = _torque(d.plant, ddtheta_f, dtheta_f, tau_sp_f, current_f)
    estimate = TorqueEstimate(
        rider_torque_nm=float(tau),
        band_nm=out.band_nm,
        stuck=out.stuck,
        angle_rad=theta_f,
        current_a=current_f,
        velocity_rad_s=dtheta_f,
    )
    state = DirectState(
        angle=angle_state, current=current_state, friction_torque=torque_state, friction=friction
    )
    return state, estimate


def direct_replay(
    d: DirectEstimator, angle_rad: np.ndarray, current_a: np.ndarray
) -> dict[str, np.ndarray]:
    """Vectorized :func:`direct_step` over a record, from :func:`direct_initial_state`.

    Returns
    -------
    dict of ndarray, shape (n,)
        ``rider_torque_nm``, ``band_nm``, ``stuck`` (bool), ``angle_rad``, ``current_a``,
        ``velocity_rad_s``; equal to iterating :func:`direct_step` (to rounding).
    """
    th = np.asarray(angle_rad, dtype=float)
    cur = np.asarray(current_a, dtype=float)
    if not (th.ndim == cur.ndim == 1 and th.size == cur.size > 0):
        raise ValueError("angle and current must be non-empty 1-D arrays of one length")
    direction = fr.replay_directions(d.friction, th, d.dt)
    stuck = direction == fr.STUCK
    theta_f, dtheta_f, ddtheta_f = filter_signal(d.svf, th)
    current_f, _, _ = filter_signal(d.svf, cur)
    # filter_signal starts at rest on its first sample; the friction filter starts at rest
    # on 0, and the first direction is always stuck (no motion before the first sample).
    pos, neg = d.friction.friction_nm
    tau_sp = np.where(direction > 0, pos, np.where(direction < 0, -neg, 0.5 * (pos - neg)))
    tau_sp_f, _, _ = filter_signal(d.svf, tau_sp)
    return {
        "rider_torque_nm": _torque(d.plant, ddtheta_f, dtheta_f, tau_sp_f, current_f),
        "band_nm": np.where(stuck, 0.5 * (pos + neg), 0.0),
        "stuck": stuck,
        "angle_rad": theta_f,
        "current_a": current_f,
        "velocity_rad_s": dtheta_f,
    }
