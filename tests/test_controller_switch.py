"""Switching the controller kind while riding (issue 12: "compared live") hands the bar over
gently: the reference blends again from the bar's angle into δ (core.haptic.restart_blend),
as on arming. Before that, the transparency controller, taking over from the PID's tracking
error, pulled the bar onto δ within a sample: on this ride the drive tripped on overcurrent
at the 18th switch (20 A). The oracle is the same ride with either kind and no switch."""

from __future__ import annotations

from lockstep import lockstep_api, lockstep_console
from lockstep import run_ticks as ticks

TOKEN = "t0ken-for-tests"
RIDER = {"profile": "sine", "torque_nm": 3.0, "frequency_hz": 0.5}
SWITCHES = 40


def ride(tmp_path, kinds: list[str]) -> tuple[str, float]:
    """8 m/s, the rider's sine; every 0.5 s the next kind of ``kinds`` (cycled): the mode at
    the end and the peak |i|."""
    console = lockstep_console(tmp_path, server={"token": TOKEN}, bike={"speed_m_s": 8.0})
    with lockstep_api(console, TOKEN) as client:
        assert client.put("/api/rider", json=RIDER).status_code == 200
        assert client.put("/api/controller", json={"kind": kinds[0]}).status_code == 200
        assert client.post("/api/arm").json()["mode"] == "RUN"
        ticks(console, round(1.5 / console.dt))
        peak = 0.0
        for k in range(SWITCHES):
            r = client.put("/api/controller", json={"kind": kinds[k % len(kinds)]})
            assert r.status_code == 200, r.text
            samples = ticks(console, round(0.5 / console.dt))
            peak = max(peak, max(abs(s.motor_current_a) for s in samples))
            if samples[-1].mode != "RUN":
                break
        return console.latest().mode, peak


def test_switching_kinds_while_riding_never_slams_the_bar(tmp_path):
    mode, peak = ride(tmp_path / "switching", ["transparent", "paper"])
    _, paper = ride(tmp_path / "paper", ["paper"])
    _, transparent = ride(tmp_path / "transparent", ["transparent"])
    assert mode == "RUN"
    assert peak <= 1.5 * max(paper, transparent), (peak, paper, transparent)
