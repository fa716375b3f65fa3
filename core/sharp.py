"""The virtual motorcycle: Sharp's (1971) linear four-degree-of-freedom model (paper section 3).

Two rigid frames joined at the steering axis (rear frame with the rider rigidly attached, front
frame = fork, handlebar and front wheel), constant forward speed ``u``, small perturbations from
straight running, rigid-disc wheels with point contact, linear tyre side forces with first-order
relaxation. Freedoms: sideslip, yaw, roll, steer; plus the two tyre forces: eight states
(eq. 1 of the paper), and the yaw angle ``ψ`` appended as a ninth state for display.

Axes and signs (Sharp's, SAE): ``x`` forward, ``y`` to the right, ``z`` down.

* ``v``  lateral velocity of ``A`` (the ground point under the rear-frame mass centre) along
  the yawing ``y`` axis, positive to the right [m/s];
* ``δ``  steer angle about the steering axis, positive = front wheel turned to the right [rad];
* ``φ``  roll angle, positive = leaning to the right [rad];
* ``ψ``  yaw angle, positive = heading turned to the right, ``r = ψ̇`` [rad, rad/s];
* ``Y_r``, ``Y_f`` tyre side forces on the machine, positive to the right [N];
* ``τ``  rider steer torque on the handlebar about the steering axis, positive turns the
  handlebar towards positive ``δ`` (so a positive step starts with ``δ̇ > 0``) [N m].

The paper writes the state as ``[v̇, δ, φ, F_y,r, F_y,f, ψ̇, δ̇, φ̇]``: its first entry is the
lateral *velocity* ``v`` (a typo: an acceleration cannot be a state of a first-order model
whose other entries are its integrals), as the nomenclature "lateral acceleration" next to
"side slip forces" also shows. We keep the paper's order and use ``v``.

Speed changes at run time: the state vector means the same thing at every speed (no state is
scaled by ``u``), so the caller switches the :class:`DiscreteSharp` for the new speed and
keeps stepping the same ``x``. :func:`discretize` is cached per ``(params, speed, dt)``, so
switching back and forth between speeds costs no matrix exponential after the first time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import lru_cache

import numpy as np

from core.discretize import zoh

# Indices into the state vector (the paper's order, eq. 1, then ψ for display).
V_LAT = 0  # v, lateral velocity of A [m/s]
DELTA = 1  # δ, steer angle [rad]
PHI = 2  # φ, roll angle [rad]
Y_R = 3  # Y_r, rear tyre side force [N]
Y_F = 4  # Y_f, front tyre side force [N]
YAW_RATE = 5  # r = ψ̇ [rad/s]
DELTA_RATE = 6  # δ̇ [rad/s]
PHI_RATE = 7  # φ̇ [rad/s]
PSI = 8  # ψ, yaw angle [rad]; integrates r, feeds nothing back
N_STATES = 9
N_DYNAMIC = 8  # eq. (1): the first eight states; ψ adds only an eigenvalue at zero

STATE_NAMES = ("v", "delta", "phi", "Y_r", "Y_f", "r", "delta_dot", "phi_dot", "psi")

# Eq. (10): C_v picks the steer angle and rate, the reference the handlebar must follow.
C_V = np.zeros((2, N_STATES))
C_V[0, DELTA] = 1.0
C_V[1, DELTA_RATE] = 1.0
C_V.flags.writeable = False


@dataclass(frozen=True)
class SharpParams:
    """Sharp's (1971) machine, SI units, Sharp's symbols and SAE axes (z down).

    Attributes
    ----------
    M_f, M_r : float
        Front and rear frame masses [kg] (rear includes the rider).
    I_rx, I_rz : float
        Rear frame roll and yaw moments of inertia about its mass centre [kg m²].
    C_rxz : float
        Rear frame product of inertia ``∫ x z dm`` in SAE axes [kg m²]; the inertia tensor's
        off-diagonal element is ``-C_rxz``.
    I_fx, I_fz : float
        Front frame moments of inertia about axes through its mass centre perpendicular and
        parallel to the steering axis [kg m²].
    C_fxz : float
        Front frame product of inertia in those axes, ``∫ x' z' dm`` [kg m²]. Sharp assumes
        the axis parallel to the steering axis is principal (``C_fxz = 0``); the field lets
        a general front frame (e.g. the Whipple bicycle benchmark) be represented exactly.
    i_fy, i_ry : float
        Spin (polar) inertias of the front and rear wheel [kg m²] (rear includes the engine
        flywheel as Sharp does).
    a : float
        Perpendicular distance from ``A`` (ground point below the rear mass centre) to the
        steering axis [m].
    b : float
        Rear contact point behind ``A`` [m].
    e : float
        Front frame mass centre ahead of the steering axis, perpendicular to it [m].
    f : float
        Front frame mass centre along the steering axis below the foot of the perpendicular
        from ``A`` [m].
    h : float
        Height of the rear frame mass centre [m].
    t_n : float
        Normal trail: perpendicular distance from the front contact point to the steering
        axis [m] (mechanical trail is ``t_n / cos ε``).
    R_f, R_r : float
        Wheel radii [m]; they enter only the gyroscopic terms ``i_y u / R``.
    epsilon : float
        Caster angle of the steering axis from the vertical [rad].
    C_f1, C_r1 : float
        Cornering stiffnesses front / rear [N/rad].
    C_f2, C_r2 : float
        Camber stiffnesses front / rear [N/rad].
    K : float
        Steering damper coefficient [N m s/rad].
    sigma : float
        Tyre relaxation length, both tyres [m].
    Z_f : float
        Front tyre vertical load in SAE axes [N]: negative (the ground pushes up).
    g : float
        Gravitational acceleration [m/s²].
    """

    M_f: float
    M_r: float
    I_rx: float
    I_rz: float
    C_rxz: float
    I_fx: float
    I_fz: float
    C_fxz: float
    i_fy: float
    i_ry: float
    a: float
    b: float
    e: float
    f: float
    h: float
    t_n: float
    R_f: float
    R_r: float
    epsilon: float
    C_f1: float
    C_f2: float
    C_r1: float
    C_r2: float
    K: float
    sigma: float
    Z_f: float
    g: float

    def __post_init__(self) -> None:
        for fld in fields(self):
            value = getattr(self, fld.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"SharpParams.{fld.name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"SharpParams.{fld.name} must be finite, got {value!r}")
        positive: tuple[str, ...] = ("M_f", "M_r", "I_rx", "I_rz", "I_fx", "I_fz", "a", "h")
        positive += ("R_f", "R_r", "sigma", "g")
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise ValueError(f"SharpParams.{name} must be positive, got {getattr(self, name)}")
        for name in ("i_fy", "i_ry", "b", "C_f1", "C_f2", "C_r1", "C_r2", "K"):
            if getattr(self, name) < 0.0:
                raise ValueError(
                    f"SharpParams.{name} must be non-negative, got {getattr(self, name)}"
                )
        if not -0.5 * math.pi < self.epsilon < 0.5 * math.pi:
            raise ValueError(f"SharpParams.epsilon must lie in (-π/2, π/2), got {self.epsilon}")
        if self.Z_f >= 0.0:
            raise ValueError(
                f"SharpParams.Z_f is the front load in z-down axes and must be negative, "
                f"got {self.Z_f}"
            )
        if self.I_rx * self.I_rz <= self.C_rxz**2:
            raise ValueError("rear frame inertia is not positive definite: I_rx I_rz <= C_rxz²")
        if self.I_fx * self.I_fz <= self.C_fxz**2:
            raise ValueError("front frame inertia is not positive definite: I_fx I_fz <= C_fxz²")

    @property
    def k(self) -> float:
        """Front frame mass centre ahead of ``A`` [m]: ``(a + e) cos ε + f sin ε``."""
        return (self.a + self.e) * math.cos(self.epsilon) + self.f * math.sin(self.epsilon)

    @property
    def j(self) -> float:
        """Front frame mass centre height [m]: ``(a + e) sin ε - f cos ε``."""
        return (self.a + self.e) * math.sin(self.epsilon) - self.f * math.cos(self.epsilon)

    @property
    def x_f(self) -> float:
        """Front contact point ahead of ``A`` [m]: ``(a - t_n) / cos ε``."""
        return (self.a - self.t_n) / math.cos(self.epsilon)

    @property
    def wheelbase(self) -> float:
        """Distance between the contact points [m]."""
        return self.b + self.x_f


def mass_matrix(p: SharpParams) -> np.ndarray:
    """Symmetric mass matrix of the lateral, yaw, roll and steer equations.

    Multiplies ``[v̇ + u r, ṙ, φ̈, δ̈]`` (the first entry is the lateral acceleration of ``A``).

    Notes
    -----
    With ``k, j`` the front mass centre's forward distance from ``A`` and its height,
    ``s = sin ε``, ``c = cos ε``::

        M = [[M_f + M_r, M_f k,  M_f j + M_r h, M_f e ],
             [M_f k,     I_ψψ,   I_ψφ,          I_ψδ  ],
             [M_f j+M_r h, I_ψφ, I_φφ,          I_φδ  ],
             [M_f e,     I_ψδ,   I_φδ,          I_δδ  ]]
        I_ψψ = I_rz + I_fx s² + I_fz c² + 2 C_fxz s c + M_f k²
        I_ψφ = M_f j k - C_rxz - (I_fx - I_fz) s c - C_fxz (c² - s²)
        I_φφ = I_rx + I_fx c² + I_fz s² - 2 C_fxz s c + M_f j² + M_r h²
        I_ψδ = I_fz c + C_fxz s + M_f e k
        I_φδ = I_fz s - C_fxz c + M_f e j
        I_δδ = I_fz + M_f e²

    Derived from the kinetic energy of the two frames (Lagrange, small angles); it agrees
    with the Sharp (1971) structure reprinted by Limebeer & Sharp (2006).
    """
    s, c = math.sin(p.epsilon), math.cos(p.epsilon)
    k, j = p.k, p.j
    m = p.M_f + p.M_r
    mh = p.M_f * j + p.M_r * p.h
    I_pp = p.I_rz + p.I_fx * s * s + p.I_fz * c * c + 2.0 * p.C_fxz * s * c + p.M_f * k * k
    I_pf = p.M_f * j * k - p.C_rxz - (p.I_fx - p.I_fz) * s * c - p.C_fxz * (c * c - s * s)
    I_ff = p.I_rx + p.I_fx * c * c + p.I_fz * s * s - 2.0 * p.C_fxz * s * c
    I_ff += p.M_f * j * j + p.M_r * p.h**2
    I_pd = p.I_fz * c + p.C_fxz * s + p.M_f * p.e * k
    I_fd = p.I_fz * s - p.C_fxz * c + p.M_f * p.e * j
    I_dd = p.I_fz + p.M_f * p.e**2
    return np.array(
        [
            [m, p.M_f * k, mh, p.M_f * p.e],
            [p.M_f * k, I_pp, I_pf, I_pd],
            [mh, I_pf, I_ff, I_fd],
            [p.M_f * p.e, I_pd, I_fd, I_dd],
        ]
    )


# Below this the model's 1/u terms (tyre lag σ/u, gyroscopic u/R) make it numerically
# meaningless long before the physics is: 0.1 m/s is a walking pace's tenth.
MIN_SPEED_M_S = 0.1
MAX_SPEED_M_S = 200.0


def _check_speed(speed_m_s: float) -> float:
    speed = float(speed_m_s)
    if not (math.isfinite(speed) and MIN_SPEED_M_S <= speed <= MAX_SPEED_M_S):
        raise ValueError(
            f"forward speed must be within [{MIN_SPEED_M_S}, {MAX_SPEED_M_S}] m/s, "
            f"got {speed_m_s!r}"
        )
    return speed


def continuous_model(p: SharpParams, speed_m_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Continuous state-space model ``ẋ = A x + B τ`` of eq. (1), plus ``ψ̇ = r``.

    Parameters
    ----------
    p : SharpParams
        The machine.
    speed_m_s : float
        Forward speed ``u`` [m/s], any positive value.

    Returns
    -------
    A : ndarray, shape (9, 9)
    B : ndarray, shape (9, 1)
        State ``[v, δ, φ, Y_r, Y_f, r, δ̇, φ̇, ψ]`` (see the module docstring), input the
        rider torque ``τ`` [N m].

    Notes
    -----
    Equations of motion (``s = sin ε``, ``c = cos ε``, ``g_f = i_fy / R_f``,
    ``g_r = i_ry / R_r``, ``Z = Z_f t_n - M_f e g``), with ``M`` from :func:`mass_matrix`
    acting on ``[v̇ + u r, ṙ, φ̈, δ̈]``::

        lateral: M[0] · (...)                                            = Y_f + Y_r
        yaw:     M[1] · (...) - (g_f + g_r) u φ̇ - g_f s u δ̇              = x_f Y_f - b Y_r
        roll:    M[2] · (...) + (g_f + g_r) u r + g_f c u δ̇
                              - (M_f j + M_r h) g φ + Z δ                 = 0
        steer:   M[3] · (...) + g_f s u r - g_f c u φ̇ + K δ̇ + Z (φ + s δ) = τ - t_n Y_f

    Tyres with relaxation length ``σ`` (slip angles ``α``, camber ``γ``)::

        (σ/u) Ẏ_r + Y_r = C_r1 (b r - v)/u + C_r2 φ
        (σ/u) Ẏ_f + Y_f = C_f1 [δ c - (v + x_f r - t_n δ̇)/u] + C_f2 (φ + s δ)

    The front-load term ``Z`` is exact for a rigid disc of any radius: the pitch change that
    keeps the front wheel on the ground is second order, and its work equals that of the load
    ``Z_f`` at the contact point (the wheel radius drops out). With very stiff tyres the model
    reproduces the Whipple bicycle benchmark (Meijaard et al. 2007), see the tests.
    """
    u = _check_speed(speed_m_s)
    s, c = math.sin(p.epsilon), math.cos(p.epsilon)
    M = mass_matrix(p)
    g_f = p.i_fy / p.R_f
    g_r = p.i_ry / p.R_r
    Z = p.Z_f * p.t_n - p.M_f * p.e * p.g
    mh = p.M_f * p.j + p.M_r * p.h

    # Left-hand-side coefficients of the four equations on the mechanical states.
    # Velocities in order [v, r, φ̇, δ̇]; the lateral acceleration v̇ + u r puts u M[:, 0] on r.
    D = np.zeros((4, 4))
    D[:, 1] = u * M[:, 0]
    D[1, 2] -= (g_f + g_r) * u  # wheel-spin gyroscopic couples (skew-symmetric)
    D[1, 3] -= g_f * s * u
    D[2, 1] += (g_f + g_r) * u
    D[2, 3] += g_f * c * u
    D[3, 1] += g_f * s * u
    D[3, 2] -= g_f * c * u
    D[3, 3] += p.K  # steering damper
    # Displacements [φ, δ]: gravity and front load (symmetric: a potential).
    S = np.array([[0.0, 0.0], [0.0, 0.0], [-mh * p.g, Z], [Z, Z * s]])
    # Generalised forces of the tyre forces [Y_f, Y_r] at the contact points.
    F_Y = np.array([[1.0, 1.0], [p.x_f, -p.b], [0.0, 0.0], [-p.t_n, 0.0]])
    F_tau = np.array([0.0, 0.0, 0.0, 1.0])

    M_inv = np.linalg.inv(M)  # design time: 4x4, well conditioned (positive definite)
    acc_rows = (V_LAT, YAW_RATE, PHI_RATE, DELTA_RATE)  # states whose derivative is M⁻¹(...)
    vel_cols = (V_LAT, YAW_RATE, PHI_RATE, DELTA_RATE)
    A = np.zeros((N_STATES, N_STATES))
    B = np.zeros((N_STATES, 1))
    Ad = -M_inv @ D
    As = -M_inv @ S
    Ay = M_inv @ F_Y
    for i, row in enumerate(acc_rows):
        for jj, col in enumerate(vel_cols):
            A[row, col] = Ad[i, jj]
        A[row, PHI] = As[i, 0]
        A[row, DELTA] = As[i, 1]
        A[row, Y_F] = Ay[i, 0]
        A[row, Y_R] = Ay[i, 1]
        B[row, 0] = (M_inv @ F_tau)[i]
    A[DELTA, DELTA_RATE] = 1.0
    A[PHI, PHI_RATE] = 1.0
    A[PSI, YAW_RATE] = 1.0

    # Tyre relaxation: Ẏ = (u/σ)(C1 α + C2 γ - Y); the 1/u of the slip angles cancels u/σ.
    w = u / p.sigma
    A[Y_R, Y_R] = -w
    A[Y_R, V_LAT] = -p.C_r1 / p.sigma
    A[Y_R, YAW_RATE] = p.C_r1 * p.b / p.sigma
    A[Y_R, PHI] = w * p.C_r2
    A[Y_F, Y_F] = -w
    A[Y_F, V_LAT] = -p.C_f1 / p.sigma
    A[Y_F, YAW_RATE] = -p.C_f1 * p.x_f / p.sigma
    A[Y_F, DELTA_RATE] = p.C_f1 * p.t_n / p.sigma
    A[Y_F, DELTA] = w * (p.C_f1 * c + p.C_f2 * s)
    A[Y_F, PHI] = w * p.C_f2
    return A, B


@dataclass(frozen=True, eq=False)
class DiscreteSharp:
    """Exact ZOH discretization of :func:`continuous_model`: ``x⁺ = Ad x + Bd τ``.

    ``Ad`` (9x9) and ``Bd`` (9x1) are read-only: instances are shared by the cache of
    :func:`discretize`.
    """

    params: SharpParams
    speed_m_s: float
    dt: float
    Ad: np.ndarray
    Bd: np.ndarray
    vehicle: str = "sharp1971"  # its name in core.vehicle.VEHICLES
    n_dynamic: int = N_DYNAMIC

    @property
    def C(self) -> np.ndarray:
        """The outputs of core.vehicle.OUTPUTS: δ, δ̇, φ, ψ, ψ̇, v."""
        return _OUTPUT_MATRIX


_OUTPUT_MATRIX = np.zeros((6, N_STATES))
for _row, _state in enumerate((DELTA, DELTA_RATE, PHI, PSI, YAW_RATE, V_LAT)):
    _OUTPUT_MATRIX[_row, _state] = 1.0
_OUTPUT_MATRIX.flags.writeable = False


@lru_cache(maxsize=256)
def _discretize_cached(p: SharpParams, speed_m_s: float, dt: float) -> DiscreteSharp:
    A, B = continuous_model(p, speed_m_s)
    Ad, Bd = zoh(A, B, dt)
    Ad.flags.writeable = False
    Bd.flags.writeable = False
    return DiscreteSharp(params=p, speed_m_s=speed_m_s, dt=dt, Ad=Ad, Bd=Bd)


def discretize(p: SharpParams, speed_m_s: float, dt: float) -> DiscreteSharp:
    """Exact zero-order-hold model at speed ``u`` and sample time ``dt`` [s], cached.

    The matrix exponential runs once per distinct ``(p, speed_m_s, dt)``; repeated calls
    return the same object, so a speed change at run time is a dictionary look-up.
    """
    speed = _check_speed(speed_m_s)
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
    return _discretize_cached(p, speed, dt)


def step(model: DiscreteSharp, x: np.ndarray, tau_nm: float) -> np.ndarray:
    """One sample with the rider torque ``τ`` [N m] held over it; returns the new state."""
    return model.Ad @ x + model.Bd[:, 0] * tau_nm


def initial_state() -> np.ndarray:
    """Upright straight running: all nine states zero."""
    return np.zeros(N_STATES)


def steer_outputs(x: np.ndarray) -> tuple[float, float]:
    """Eq. (10): ``(δ, δ̇)`` [rad, rad/s], the reference for the handlebar position loop."""
    return float(x[DELTA]), float(x[DELTA_RATE])
