"""Excitation signals of the paper's identification and validation runs (section 4.2, 5).

Every signal is a pure function of time, vectorized: pass a float and get a float, pass an
array and get an array of the same shape. Defaults are the paper's:

* identification: linear chirp 0.1–2 Hz, 3 V (section 4.2), :data:`IDENTIFICATION_CHIRP`;
* validation: linear chirp 0.1–4 Hz, 1 V (Fig. 5), :data:`VALIDATION_CHIRP`, and a bipolar
  rectangle of 1 V (Fig. 6), :data:`VALIDATION_RECTANGLE`;
* observer experiment: PWM of 40 % duty, 5 V (section 5), :data:`OBSERVER_PWM`.

A run can be described as data with the frozen ``*Spec`` dataclasses and evaluated with
:func:`evaluate`; :func:`spec_from_dict` rebuilds a spec from ``spec.as_dict()``.

The paper gives neither the duration of its chirps nor the period of its rectangle; 60 s and
4 s are our assumptions (a 60 s sweep spends ~30 periods below 1 Hz).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import ClassVar

import numpy as np

__all__ = [
    "IDENTIFICATION_CHIRP",
    "OBSERVER_PWM",
    "VALIDATION_CHIRP",
    "VALIDATION_RECTANGLE",
    "ChirpSpec",
    "PwmSpec",
    "RectangleSpec",
    "SignalSpec",
    "SineSpec",
    "StepSpec",
    "ZeroSpec",
    "bipolar_rectangle",
    "chirp",
    "evaluate",
    "pwm",
    "sine",
    "spec_from_dict",
    "step",
]

FloatOrArray = float | np.ndarray


def _finite(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return float(value)


def _positive(name: str, value: float) -> float:
    value = _finite(name, value)
    if value <= 0.0:
        raise ValueError(f"{name} must be positive, got {value!r}")
    return value


def _non_negative(name: str, value: float) -> float:
    value = _finite(name, value)
    if value < 0.0:
        raise ValueError(f"{name} must be non-negative, got {value!r}")
    return value


def _time(t: FloatOrArray) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if not np.all(np.isfinite(t)):
        raise ValueError("t must be finite seconds")
    return t


def _out(t: np.ndarray, y: np.ndarray) -> FloatOrArray:
    return float(y) if t.ndim == 0 else y


def chirp(
    t: FloatOrArray,
    *,
    f0_hz: float = 0.1,
    f1_hz: float = 2.0,
    duration_s: float = 60.0,
    amplitude_v: float = 3.0,
) -> FloatOrArray:
    """Linear sine sweep from ``f0_hz`` to ``f1_hz`` over ``[0, duration_s]``, zero outside.

    Defaults are the identification chirp of section 4.2 (0.1–2 Hz, 3 V). The validation chirp
    of Fig. 5 is ``f1_hz=4.0, amplitude_v=1.0`` (:data:`VALIDATION_CHIRP`).

    Notes
    -----
    ``y(t) = A sin(2π (f0 t + (f1 - f0) t² / (2 T)))`` for ``0 ≤ t ≤ T``: the instantaneous
    frequency ``f0 + (f1 - f0) t / T`` rises linearly; ``y(0) = 0``, so the signal starts
    without a jump.
    """
    f0 = _non_negative("f0_hz", f0_hz)
    f1 = _non_negative("f1_hz", f1_hz)
    T = _positive("duration_s", duration_s)
    A = _finite("amplitude_v", amplitude_v)
    t = _time(t)
    phase = 2.0 * np.pi * (f0 * t + 0.5 * (f1 - f0) / T * t * t)
    y = np.where((t >= 0.0) & (t <= T), A * np.sin(phase), 0.0)
    return _out(t, y)


def bipolar_rectangle(
    t: FloatOrArray, *, period_s: float = 4.0, amplitude_v: float = 1.0
) -> FloatOrArray:
    """Square wave: ``+A`` over the first half of each period, ``-A`` over the second (Fig. 6).

    Periodic over all ``t`` (``t = 0`` starts a ``+A`` half).
    """
    P = _positive("period_s", period_s)
    A = _finite("amplitude_v", amplitude_v)
    t = _time(t)
    y = np.where(np.mod(t, P) < 0.5 * P, A, -A)
    return _out(t, y)


def step(t: FloatOrArray, *, t0_s: float = 0.0, amplitude: float = 1.0) -> FloatOrArray:
    """``amplitude`` for ``t ≥ t0_s``, 0 before."""
    t0 = _finite("t0_s", t0_s)
    A = _finite("amplitude", amplitude)
    t = _time(t)
    return _out(t, np.where(t >= t0, A, 0.0))


def sine(t: FloatOrArray, *, frequency_hz: float, amplitude: float) -> FloatOrArray:
    """``amplitude sin(2π f t)``, over all ``t``."""
    f = _non_negative("frequency_hz", frequency_hz)
    A = _finite("amplitude", amplitude)
    t = _time(t)
    return _out(t, A * np.sin(2.0 * np.pi * f * t))


def pwm(
    t: FloatOrArray, *, duty: float = 0.4, amplitude_v: float = 5.0, period_s: float = 1.0
) -> FloatOrArray:
    """Unipolar PWM: ``amplitude_v`` over the first ``duty`` of each period, 0 after.

    Defaults are the observer experiment of section 5 (40 %, 5 V); the paper gives no period,
    1 s is our assumption. Periodic over all ``t``.
    """
    d = _finite("duty", duty)
    if not 0.0 <= d <= 1.0:
        raise ValueError(f"duty must be within [0, 1], got {duty!r}")
    A = _finite("amplitude_v", amplitude_v)
    P = _positive("period_s", period_s)
    t = _time(t)
    return _out(t, np.where(np.mod(t, P) < d * P, A, 0.0))


# --- Runs as data ------------------------------------------------------------------------


class _Spec:
    """Shared behaviour: validation by evaluating once, and a dict form with ``kind``."""

    KIND: ClassVar[str]

    def __post_init__(self) -> None:
        evaluate(self, 0.0)  # type: ignore[arg-type]  # subclasses are the SignalSpec union

    def as_dict(self) -> dict[str, float | str]:
        """``{"kind": ..., **fields}``; :func:`spec_from_dict` is the inverse."""
        return {"kind": self.KIND, **asdict(self)}  # type: ignore[call-overload]


@dataclass(frozen=True)
class ChirpSpec(_Spec):
    """A :func:`chirp`; defaults are the identification chirp (0.1–2 Hz, 3 V, 60 s)."""

    KIND: ClassVar[str] = "chirp"
    f0_hz: float = 0.1
    f1_hz: float = 2.0
    duration_s: float = 60.0
    amplitude_v: float = 3.0


@dataclass(frozen=True)
class RectangleSpec(_Spec):
    """A :func:`bipolar_rectangle`; defaults are Fig. 6 (1 V, period assumed 4 s)."""

    KIND: ClassVar[str] = "rectangle"
    period_s: float = 4.0
    amplitude_v: float = 1.0


@dataclass(frozen=True)
class StepSpec(_Spec):
    """A :func:`step`."""

    KIND: ClassVar[str] = "step"
    t0_s: float = 0.0
    amplitude: float = 1.0


@dataclass(frozen=True)
class SineSpec(_Spec):
    """A :func:`sine`."""

    KIND: ClassVar[str] = "sine"
    frequency_hz: float = 0.5
    amplitude: float = 1.0


@dataclass(frozen=True)
class PwmSpec(_Spec):
    """A :func:`pwm`; defaults are section 5 (40 %, 5 V, period assumed 1 s)."""

    KIND: ClassVar[str] = "pwm"
    duty: float = 0.4
    amplitude_v: float = 5.0
    period_s: float = 1.0


@dataclass(frozen=True)
class ZeroSpec(_Spec):
    """No excitation (0 V): for hands-on runs and rest periods."""

    KIND: ClassVar[str] = "zero"


SignalSpec = ChirpSpec | RectangleSpec | StepSpec | SineSpec | PwmSpec | ZeroSpec

_SPECS: dict[str, type] = {
    cls.KIND: cls for cls in (ChirpSpec, RectangleSpec, StepSpec, SineSpec, PwmSpec, ZeroSpec)
}


def evaluate(spec: SignalSpec, t: FloatOrArray) -> FloatOrArray:
    """The signal a spec describes, at time(s) ``t`` [s]."""
    if isinstance(spec, ChirpSpec):
        return chirp(
            t,
            f0_hz=spec.f0_hz,
            f1_hz=spec.f1_hz,
            duration_s=spec.duration_s,
            amplitude_v=spec.amplitude_v,
        )
    if isinstance(spec, RectangleSpec):
        return bipolar_rectangle(t, period_s=spec.period_s, amplitude_v=spec.amplitude_v)
    if isinstance(spec, StepSpec):
        return step(t, t0_s=spec.t0_s, amplitude=spec.amplitude)
    if isinstance(spec, SineSpec):
        return sine(t, frequency_hz=spec.frequency_hz, amplitude=spec.amplitude)
    if isinstance(spec, PwmSpec):
        return pwm(t, duty=spec.duty, amplitude_v=spec.amplitude_v, period_s=spec.period_s)
    if isinstance(spec, ZeroSpec):
        tt = _time(t)
        return _out(tt, np.zeros_like(tt))
    raise TypeError(f"not a signal spec: {spec!r}")


def spec_from_dict(data: dict[str, object]) -> SignalSpec:
    """Rebuild a spec from ``{"kind": ..., field: value, ...}``; unknown kind or key → error."""
    if not isinstance(data, dict) or "kind" not in data:
        raise ValueError(f"a signal spec needs a 'kind', got {data!r}")
    kind = data["kind"]
    if kind not in _SPECS:
        raise ValueError(f"unknown signal kind {kind!r}; expected one of {sorted(_SPECS)}")
    cls = _SPECS[kind]
    names = {f.name for f in fields(cls)}
    extra = set(data) - names - {"kind"}
    if extra:
        raise ValueError(f"unknown field(s) {sorted(extra)} for signal kind {kind!r}")
    return cls(**{k: v for k, v in data.items() if k != "kind"})


IDENTIFICATION_CHIRP = ChirpSpec()
"""Section 4.2: chirp 0.1–2 Hz, 3 V (duration assumed 60 s)."""
VALIDATION_CHIRP = ChirpSpec(f0_hz=0.1, f1_hz=4.0, duration_s=60.0, amplitude_v=1.0)
"""Fig. 5: chirp 0.1–4 Hz, 1 V (duration assumed 60 s)."""
VALIDATION_RECTANGLE = RectangleSpec()
"""Fig. 6: bipolar rectangle, 1 V (period assumed 4 s)."""
OBSERVER_PWM = PwmSpec()
"""Section 5: PWM 40 %, 5 V (period assumed 1 s)."""
