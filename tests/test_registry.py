"""The generic registry: order, default, and unknown names that say what is known."""

import pytest

from core.registry import Registry, UnknownKindError


def test_register_get_and_order() -> None:
    r: Registry[int] = Registry("estimator")
    r.register("kalman", 1, label="Kalman", description="steady-state Kalman filter")
    r.register("luenberger", 2, label="Luenberger", description="pole placement")
    assert r.names() == ("kalman", "luenberger")
    assert r.default == "kalman"
    assert r.get("luenberger") == 2
    assert "kalman" in r and "direct" not in r
    assert [e.label for e in r] == ["Kalman", "Luenberger"]


def test_unknown_name_lists_the_known_ones() -> None:
    r: Registry[int] = Registry("controller")
    r.register("paper", 0, label="PID", description="eq. 14-16")
    with pytest.raises(UnknownKindError, match="unknown controller 'x'; known: paper"):
        r.get("x")


def test_duplicates_and_bad_names_are_refused() -> None:
    r: Registry[int] = Registry("rig")
    r.register("simulated", 0, label="sim", description="d")
    with pytest.raises(ValueError, match="twice"):
        r.register("simulated", 1, label="sim", description="d")
    with pytest.raises(ValueError, match="letters"):
        r.register("a b", 1, label="x", description="d")
    with pytest.raises(LookupError):
        _ = Registry[int]("empty").default
