"""The whole haptic loop as one linear discrete-time system: poles, margins, θ_h/δ response.

What must be stable is not the handlebar position loop alone: the rider-torque estimate ``τ̂``
feeds the bike model (eq. 1, 10), whose ``δ`` is the reference of the controller, which moves
the bar that the rider's hands hold. This module assembles, at the loop's sample time and with
exact ZOH for every continuous part, the closed loop of

* the **rig**: handlebar + belt + DC motor (eq. 11-13) of the *true* plant (which may differ from
  the one the blocks were designed for), with the rider's **hands** as a spring–damper–inertia
  on the bar: ``τ_h = τ_r − k θ_h − c θ̇_h − J_hand θ̈_h`` (``J_hand`` adds to ``J_eq``, ``c`` to
  ``β_eq``, ``k`` is a new restoring term); ``τ_r`` is the rider's own (exogenous) torque;
* the **measurement**: ``[θ_h, i]`` at the tick, optionally ``delay_samples`` older;
* the **torque estimator** (paper's observer, current form, linear part: ``τ_sp = 0``);
* the **bike** (any core.vehicle, its dynamic states; the integrating ones — yaw angle — feed
  nothing back and are dropped);
* the **controller**, given by its linear realization (``core.pid.linear_realization`` or
  ``core.transparency.linear_realization``): ``ξ_k = A_c ξ_{k−1} + B_c v_k``,
  ``u_k = C_c ξ_{k−1} + D_c v_k`` with ``v = [θ_meas, i_meas, u_{k−1}, δ_k, δ_{k+1|k}]``.

Tick ``k`` in order (as backend/control/runtime.py runs it): measure; estimator update with
``u_{k−1}``; bike step with ``τ̂_k``; controller; the voltage ``u_k`` is held over the next
period. State after tick ``k``: ``S_k = [x_p(t_{k+1}), measurement delay line, x̂_k, x_b,k,
ξ_k, u_k]``. Each quantity of the tick is written as a matrix over ``S_{k−1}`` (and the
exogenous ``τ_r``), and composed in the tick's order: ``S_k = M S_{k−1} + b τ_r``.

Dry friction, saturation, slew and quantization are left out (linear analysis); the tick-by-tick
simulation on the nonlinear rig simulator is the cross-check (tests/test_haptic_analysis.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core import observer as ob
from core import vehicle as vh
from core.discretize import delay_split, zoh
from core.handlebar import HandlebarParams

__all__ = [
    "ClosedLoop",
    "ControllerRealization",
    "Hands",
    "LoopStability",
    "closed_loop",
    "frequency_response",
    "ideal_poles",
    "loop_stability",
]

_DELTA, _DELTA_RATE = vh.OUTPUTS.index("steer_angle_rad"), vh.OUTPUTS.index("steer_rate_rad_s")


@dataclass(frozen=True)
class Hands:
    """The rider's hands on the bar: spring, damper and the inertia they add."""

    stiffness_nm_per_rad: float = 0.0
    damping_nm_s_per_rad: float = 0.0
    inertia_kg_m2: float = 0.0

    def __post_init__(self) -> None:
        for name in ("stiffness_nm_per_rad", "damping_nm_s_per_rad", "inertia_kg_m2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"Hands.{name} must be non-negative and finite, got {value!r}")


@dataclass(frozen=True, eq=False)
class ControllerRealization:
    """``ξ_k = A ξ_{k−1} + B v_k``, ``u_k = C ξ_{k−1} + D v_k``.

    ``v = [θ_meas, i_meas, u_{k−1}, δ_k, δ_{k+1|k}]``.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray


def rig_model(plant: HandlebarParams, hands: Hands) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous ``(A, b_u, b_r)`` of the bar held by ``hands``, state ``[θ̇_h, i, θ_h]``."""
    J = plant.J_eq + hands.inertia_kg_m2
    A = np.array(
        [
            [
                -(plant.beta_eq + hands.damping_nm_s_per_rad) / J,
                plant.N_1 * plant.k_t / J,
                -hands.stiffness_nm_per_rad / J,
            ],  # eq. 11, mechanical, hands added
            [-plant.N_1 * plant.k_e / plant.L, -plant.R / plant.L, 0.0],  # eq. 11, electrical
            [1.0, 0.0, 0.0],
        ]
    )
    b_u = np.array([0.0, 1.0 / plant.L, 0.0])
    b_r = np.array([1.0 / J, 0.0, 0.0])
    return A, b_u, b_r


@dataclass(frozen=True, eq=False)
class ClosedLoop:
    """``S_k = M S_{k−1} + b τ_r`` and the rows reading the telemetry's θ_h and δ.

    ``theta_row @ S_{k−1}`` is the encoder angle recorded at tick ``k`` (``θ_h(t_k)``);
    ``delta_row @ S_k`` the δ recorded at tick ``k``.
    """

    M: np.ndarray
    b: np.ndarray
    theta_row: np.ndarray
    delta_row: np.ndarray
    dt: float

    @property
    def poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.M)


def closed_loop(
    *,
    plant: HandlebarParams,
    estimator: ob.TorqueObserver,
    bike: vh.DiscreteVehicle,
    controller: ControllerRealization,
    dt: float,
    hands: Hands | None = None,
    delay_samples: float = 0,
    delayed: tuple[str, ...] = ("estimator", "controller"),
) -> ClosedLoop:
    """Assemble the loop (module docstring). ``plant`` is the *true* rig; the estimator and the
    controller carry the plant they were designed for (and the delay they were designed for:
    a delay-aware estimator's voltage delay line is part of the loop). ``delay_samples``: how
    late the measurement is, in samples, whole or not (a fraction ``f`` reads the plant at
    ``t_k − f dt``, exact ZOH over the sub-interval). ``delayed`` names who reads the delayed
    measurement (the others read it at the tick): a diagnosis of which path fails."""
    if not set(delayed) <= {"estimator", "controller"}:
        raise ValueError(f"delayed must name 'estimator' and/or 'controller', got {delayed!r}")
    if (
        isinstance(delay_samples, bool)
        or not isinstance(delay_samples, int | float)
        or not (math.isfinite(delay_samples) and delay_samples >= 0)
    ):
        raise ValueError(f"delay_samples must be a non-negative number, got {delay_samples!r}")
    if abs(estimator.dt - dt) > 1e-12 or abs(bike.dt - dt) > 1e-12:
        raise ValueError("estimator, bike and loop must share one sample time")
    hands = hands or Hands()
    A, b_u, b_r = rig_model(plant, hands)
    Phi, G = zoh(A, np.column_stack([b_u, b_r]), dt)  # exact: u and τ_r held over the period
    g_u, g_r = G[:, 0], G[:, 1]
    Cy = np.zeros((2, 3))
    Cy[0, 2] = 1.0  # θ_h
    Cy[1, 1] = 1.0  # i
    n_c = controller.A.shape[0]
    whole, frac = delay_split(float(delay_samples), 1.0)
    # the measurement delay line: whole samples of [θ_h, i]; with a fraction f, the plant
    # state at f dt before each of the last whole + 1 ticks (3 each)
    slots, slot = (whole, 2) if frac == 0.0 else (whole + 1, 3)
    # the estimator's own voltage delay line (delay-aware design): u_{k−2} … u_{k−m_e−2}
    n_uh = 0 if estimator.delay_s == 0.0 else estimator.delay_samples + 1
    nb = bike.n_dynamic
    c_delta = np.asarray(bike.C)[_DELTA, :nb]
    sizes = {
        "xp": 3,
        "buf": slots * slot,
        "uh": n_uh,
        "xo": estimator.Ad.shape[0],
        "xb": nb,
        "xi": n_c,
        "u": 1,
    }
    off: dict[str, slice] = {}
    pos = 0
    for key, size in sizes.items():
        off[key] = slice(pos, pos + size)
        pos += size
    n = pos

    def sel(key: str) -> np.ndarray:
        E = np.zeros((sizes[key], n))
        E[:, off[key]] = np.eye(sizes[key])
        return E

    # every quantity of tick k as [matrix over S_{k-1} | column for τ_r,k]
    xp_now, u_prev = sel("xp"), sel("u")
    y_now = Cy @ xp_now
    buf = sel("buf")  # oldest first
    if slots == 0:
        y = y_now
    elif frac == 0.0:  # [y(t_{k−D}), …, y(t_{k−1})]
        y = buf[0:2]
    else:  # [x(t_{k−m} − f dt), …, x(t_k − f dt)]
        y = Cy @ buf[0:3]
    n_o = estimator.Ad.shape[0]
    IMC = np.eye(n_o) - estimator.gain @ estimator.C
    y_est = y if "estimator" in delayed else y_now
    y_ctl = y if "controller" in delayed else y_now
    early, late = estimator.voltage_columns
    if n_uh:  # u_{k−m_e−1} and u_{k−m_e−2} from [u_{k−1}, u_{k−2}, …]
        past = np.vstack([u_prev, sel("uh")])
        m_e = estimator.delay_samples
        x_bar = (
            estimator.Ad @ sel("xo") + np.outer(late, past[m_e]) + np.outer(early, past[m_e + 1])
        )
        uh_new = past[:-1]
    else:
        x_bar = estimator.Ad @ sel("xo") + np.outer(late, u_prev[0])
        uh_new = np.zeros((0, n))
    xo = IMC @ x_bar + estimator.gain @ y_est
    tau_hat = xo[ob.O_TORQUE]
    Ab = np.asarray(bike.Ad)[:nb, :nb]
    bb = np.asarray(bike.Bd)[:nb, 0]
    xb = Ab @ sel("xb") + np.outer(bb, tau_hat)
    delta = c_delta @ xb
    delta_next = c_delta @ (Ab @ xb + np.outer(bb, tau_hat))
    v = np.vstack([y_ctl, u_prev, delta, delta_next])
    xi_prev = sel("xi")
    xi = controller.A @ xi_prev + controller.B @ v
    u = controller.C @ xi_prev + controller.D @ v
    xp_next = Phi @ xp_now + np.outer(g_u, u[0])
    b = np.zeros(n)
    b[off["xp"]] = g_r  # τ_r held over the period after tick k, like u_k
    if slots == 0:
        buf_new = np.zeros((0, n))
    elif frac == 0.0:
        buf_new = np.vstack([buf[2:], y_now])
    else:  # x(t_{k+1} − f dt): (1 − f) dt of u_k and τ_r,k from x(t_k)
        Phi_f, G_f = zoh(A, np.column_stack([b_u, b_r]), (1.0 - frac) * dt)
        buf_new = np.vstack([buf[3:], Phi_f @ xp_now + np.outer(G_f[:, 0], u[0])])
        b[off["buf"].stop - 3 : off["buf"].stop] = G_f[:, 1]
    M = np.vstack([xp_next, buf_new, uh_new, xo, xb, xi, u])
    theta_row = np.zeros(n)
    theta_row[off["xp"].start + 2] = 1.0
    delta_row = np.zeros(n)
    delta_row[off["xb"]] = c_delta
    return ClosedLoop(M=M, b=b, theta_row=theta_row, delta_row=delta_row, dt=float(dt))


def ideal_poles(bike: vh.DiscreteVehicle, hands: Hands | None = None) -> np.ndarray:
    """Poles of the bike held by ``hands`` with a *perfectly* transparent bar (θ_h ≡ δ).

    The hands act on the steer: ``τ = τ_r − k δ − c δ̇ − J_hand δ̈``, ``δ̈ = a_δ̈ x + b_δ̈ τ``,
    solved for ``τ``; exact ZOH at the bike's ``dt``. What the loop must reproduce, not beat:
    an unstable mode here (the bike's capsize at 20 m/s) belongs to the motorcycle.
    """
    hands = hands or Hands()
    nb = bike.n_dynamic
    A, B = vh.VEHICLES.get(bike.vehicle).continuous_model(bike.params, bike.speed_m_s)
    A, B = A[:nb, :nb], B[:nb, 0]
    C = np.asarray(bike.C)[:, :nb]
    c_d, c_r = C[_DELTA], C[_DELTA_RATE]
    k_row = hands.stiffness_nm_per_rad * c_d + hands.damping_nm_s_per_rad * c_r
    jh = hands.inertia_kg_m2
    # δ̈ = c_δ̇ (A x + B τ); τ (1 + J_h c_δ̇ B) = τ_r − (k_row + J_h c_δ̇ A) x
    denom = 1.0 + jh * float(c_r @ B)
    F = -(k_row + jh * (c_r @ A)) / denom
    Ad, _ = zoh(A + np.outer(B, F), B / denom, bike.dt)
    return np.linalg.eigvals(Ad)


@dataclass(frozen=True)
class LoopStability:
    """Verdict on a closed loop: stable when it adds no unstable mode to the held bike."""

    stable: bool
    rig_radius: float  # largest |z| once the held bike's own unstable modes are set aside
    spectral_radius: float
    bike_unstable: int  # how many modes of the ideal (bike + hands) are outside |z| = 1
    poles: tuple[complex, ...]


def loop_stability(loop: ClosedLoop, ideal: np.ndarray, margin: float = 0.0) -> LoopStability:
    """Stable iff the loop has no more poles on or outside ``|z| = 1 − margin`` than the ideal
    bike + hands has outside ``|z| = 1``, and those lie next to the ideal ones (≤ 0.01)."""
    poles = np.linalg.eigvals(loop.M)
    ideal = np.asarray(ideal)
    bad_ideal = ideal[np.abs(ideal) >= 1.0]
    rest = list(poles)
    matched = True
    for z in bad_ideal:
        j = int(np.argmin([abs(p - z) for p in rest]))
        matched = matched and abs(rest[j] - z) <= 0.01
        rest.pop(j)
    radius = float(max(abs(p) for p in rest)) if rest else 0.0
    finite = bool(np.all(np.isfinite(poles)))
    return LoopStability(
        stable=finite and matched and radius < 1.0 - margin,
        rig_radius=radius,
        spectral_radius=float(np.max(np.abs(poles))),
        bike_unstable=int(bad_ideal.size),
        poles=tuple(complex(p) for p in poles),
    )


def frequency_response(loop: ClosedLoop, frequency_hz: np.ndarray) -> np.ndarray:
    """``θ_h/δ`` at ``frequency_hz`` for a rider-torque input (complex), both as recorded at the
    same tick: ``θ_h(z) = z⁻¹ θ_row X(z)``, ``δ(z) = δ_row X(z)``, ``X = (zI − M)⁻¹ b``."""
    f = np.atleast_1d(np.asarray(frequency_hz, dtype=float))
    n = loop.M.shape[0]
    out = np.empty(f.size, dtype=complex)
    for j, fj in enumerate(f):
        z = np.exp(2j * math.pi * fj * loop.dt)
        X = np.linalg.solve(z * np.eye(n) - loop.M, loop.b)
        out[j] = (loop.theta_row @ X) / z / (loop.delta_row @ X)
    return out
